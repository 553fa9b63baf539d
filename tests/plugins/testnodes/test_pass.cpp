#include <kestrel/plugin.hpp>

namespace {

class TestPass final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test pass-through: forwards the frame unchanged.\n"
        "  {\"id\": \"p\", \"type\": \"test_pass\", \"inputs\": {\"image\": \"src.image\"}}");
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("image").follows("image");
  }
  void process(kestrel::Context& ctx) override { ctx.forward("image", "image"); }
};

}  // namespace

KESTREL_NODE(TestPass, "test_pass");
