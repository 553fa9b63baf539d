#include <kestrel/plugin.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// AR.Drone paper, preprocessing step 1: the colour frame to one 8-bit gray channel.
class Grayscale final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Converts a bgr8 or rgb8 frame to mono8 (ITU-R BT.601 weights); mono8 passes through\n"
        "unchanged, without a copy.\n"
        "  {\"id\": \"gray\", \"type\": \"grayscale\", \"inputs\": {\"image\": \"camera.image\"}}");
    s.input<kestrel::Image>("image").encodings({"bgr8", "rgb8", "mono8"});
    s.output<kestrel::Image>("image").follows("image").encodings({"mono8"}).doc("the input's size");
    s.reentrant();
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    if (in->encoding == "mono8") return ctx.forward("image", "image");
    int code;
    if (in->encoding == "bgr8")
      code = cv::COLOR_BGR2GRAY;
    else if (in->encoding == "rgb8")
      code = cv::COLOR_RGB2GRAY;
    else
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           "grayscale takes bgr8, rgb8 or mono8, not " + in->encoding);
    auto out = ctx.reuse<kestrel::Image>("image");  // a frame of the same size keeps its block
    cv::cvtColor(in->mat, out->mat, code);
    out->encoding = "mono8";
    ctx.emit("image", std::move(out));
  }
};

}  // namespace

KESTREL_NODE(Grayscale, "grayscale");
