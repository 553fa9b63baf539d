#include "test_value.hpp"

namespace {

// Forwards only some values: a branch that emits less than it takes, so that a join behind
// it waits while its other input's queue fills.
class TestGate final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test gate: forwards the values whose seq is a multiple of `every` (0: none).\n"
        "  {\"id\": \"gate\", \"type\": \"test_gate\", \"inputs\": {\"value\": \"src.value\"},\n"
        "   \"params\": {\"every\": 10}}");
    s.input<kestrel_test::Value>("value");
    s.output<kestrel_test::Value>("value");
    s.param<int>("every", 1, "forward seq 0, every, 2*every, ...; 0: nothing").range(0, 1000000);
  }
  void configure(const kestrel::Params& p) override { every_ = p.get<int>("every"); }
  void process(kestrel::Context& ctx) override {
    if (every_ > 0 && ctx.header().seq % std::uint64_t(every_) == 0) ctx.forward("value", "value");
  }

 private:
  int every_ = 1;
};

}  // namespace

KESTREL_NODE(TestGate, "test_gate");
