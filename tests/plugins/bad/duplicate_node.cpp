// Defines a node type that the test plugin already defines.
#include <kestrel/plugin.hpp>

namespace {
class Again final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("image");
  }
  void process(kestrel::Context& ctx) override { ctx.forward("image", "image"); }
};
}  // namespace

KESTREL_NODE(Again, "test_pass");
