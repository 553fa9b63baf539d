#include "test_value.hpp"

namespace {

// Two matched inputs and one optional `latest` input: the multi-input rules in one node.
class TestAdd final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test adder: sum = a + b (+ bias, its newest value, when wired).\n"
        "  {\"id\": \"add\", \"type\": \"test_add\",\n"
        "   \"inputs\": {\"a\": \"x.value\", \"b\": \"y.value\"}}");
    s.input<kestrel_test::Value>("a");
    s.input<kestrel_test::Value>("b");
    s.input<kestrel_test::Value>("bias").optional().latest();
    s.output<kestrel_test::Value>("sum");
  }
  void process(kestrel::Context& ctx) override {
    auto bias = ctx.input<kestrel_test::Value>("bias");
    ctx.emit("sum",
             kestrel_test::Value{ctx.input<kestrel_test::Value>("a")->v +
                                 ctx.input<kestrel_test::Value>("b")->v + (bias ? bias->v : 0)});
  }
};

}  // namespace

KESTREL_NODE(TestAdd, "test_add");
