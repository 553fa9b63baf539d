#include "test_value.hpp"

namespace {

// Holds every block it receives until stop, and publishes how many it holds.
class TestHold final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test sink that holds every blob until stop; metric `held` is their count.\n"
        "  {\"id\": \"hold\", \"type\": \"test_hold\", \"inputs\": {\"blob\": \"alloc.blob\"}}");
    s.input<kestrel_test::Blob>("blob");
  }
  void start() override { held_.reserve(1024); }
  void process(kestrel::Context& ctx) override {
    held_.push_back(ctx.input<kestrel_test::Blob>("blob"));
    ctx.metric("held", held_.size());
  }
  void stop() override { held_.clear(); }

 private:
  std::vector<std::shared_ptr<const kestrel_test::Blob>> held_;
};

}  // namespace

KESTREL_NODE(TestHold, "test_hold");
