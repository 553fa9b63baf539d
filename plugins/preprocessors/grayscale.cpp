#include <kestrel/plugin.hpp>
#include <kestrel/vision/device.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// AR.Drone paper, preprocessing step 1: the colour frame to one 8-bit gray channel.
class Grayscale final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Converts a bgr8 or rgb8 frame to mono8 (ITU-R BT.601 weights); mono8 passes through\n"
        "unchanged, without a copy. device opencl: the conversion runs as OpenCV's OpenCL\n"
        "kernel (upload, cvtColor on a cv::UMat, download); mono8 still passes through.\n"
        "  {\"id\": \"gray\", \"type\": \"grayscale\", \"inputs\": {\"image\": \"camera.image\"}}");
    s.input<kestrel::Image>("image").encodings({"bgr8", "rgb8", "mono8"});
    s.output<kestrel::Image>("image").follows("image").encodings({"mono8"}).doc("the input's size");
    kestrel::vision::DeviceParam::declare(s);
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override { device_.configure(p); }
  void start() override { device_.start(context()); }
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
    if (device_.opencl()) {
      kestrel::vision::on_umat(ctx, in->mat, out->mat, [&](const cv::UMat& src, cv::UMat& dst) {
        cv::cvtColor(src, dst, code);
      });
    } else {
      cv::cvtColor(in->mat, out->mat, code);
    }
    out->encoding = "mono8";
    ctx.emit("image", std::move(out));
  }

 private:
  kestrel::vision::DeviceParam device_;  // resolved in start, only read after
};

}  // namespace

KESTREL_NODE(Grayscale, "grayscale");
