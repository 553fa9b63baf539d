#include <kestrel/plugin.hpp>

class Invert final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc("Inverts an 8-bit image: every pixel p becomes 255 - p.");
    s.input<kestrel::Image>("image").encodings({"mono8", "bgr8", "rgb8"});
    s.output<kestrel::Image>("image").follows("image");  // the input's encoding and size
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    ctx.emit("image", kestrel::Image{255 - in->mat, in->encoding});
  }
};
KESTREL_NODE(Invert, "invert");
