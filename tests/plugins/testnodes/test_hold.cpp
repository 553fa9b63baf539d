#include <stdlib.h>

#include "test_value.hpp"

namespace {

// Holds every block it receives until stop, and publishes how many it holds.
class TestHold final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test sink that holds every blob until stop; metric `held` is their count. With\n"
        "`grow_to`, reallocs each malloc-family block it gets to that size.\n"
        "  {\"id\": \"hold\", \"type\": \"test_hold\", \"inputs\": {\"blob\": \"alloc.blob\"}}");
    s.input<kestrel_test::Blob>("blob");
    s.param<int>("grow_to", 0, "realloc each malloc-family block it gets to this size (0: no)")
        .range(0, 100000000);
  }
  void configure(const kestrel::Params& p) override {
    grow_to_ = static_cast<std::size_t>(p.get<int>("grow_to"));
  }
  void start() override { held_.reserve(1024); }
  void process(kestrel::Context& ctx) override {
    held_.push_back(ctx.input<kestrel_test::Blob>("blob"));
    const auto& raw = held_.back()->raw;
    if (grow_to_ > 0 && raw && raw->release == ::free) {  // a block another node allocated
      void* q = ::realloc(raw->p, grow_to_);
      if (!q) throw std::bad_alloc();
      raw->p = q;
      raw->size = grow_to_;
    }
    ctx.metric("held", held_.size());
  }
  void stop() override { held_.clear(); }

 private:
  std::size_t grow_to_ = 0;
  std::vector<std::shared_ptr<const kestrel_test::Blob>> held_;
};

}  // namespace

KESTREL_NODE(TestHold, "test_hold");
