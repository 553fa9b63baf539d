#include <kestrel/plugin.hpp>
#include <kestrel/vision/device.hpp>
#include <kestrel/vision/gray.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// Canny's edge detector (the thesis's preprocessing of circular targets, Table 2.3).
class Canny final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Canny edges of the gray channel (colour frames are converted, BT.601): Sobel\n"
        "gradients of `aperture` size, non-maximum suppression, then hysteresis: a pixel\n"
        "whose gradient exceeds high is an edge, one above low is an edge when it joins one.\n"
        "l2_gradient measures the gradient as sqrt(gx^2 + gy^2) instead of |gx| + |gy|.\n"
        "device opencl: gray conversion and Canny as OpenCV's OpenCL kernels on a cv::UMat.\n"
        "  {\"id\": \"edges\", \"type\": \"canny\", \"inputs\": {\"image\": \"gray.image\"},\n"
        "   \"params\": {\"low\": 50, \"high\": 150}}");
    s.input<kestrel::Image>("image").encodings({"mono8", "bgr8", "rgb8"});
    s.output<kestrel::Image>("edges").follows("image").encodings({"mono8"}).doc(
        "255 on edge pixels, the input's size");
    s.param<double>("low", 50.0, "hysteresis: lower gradient threshold").range(0, 1e6);
    s.param<double>("high", 150.0, "hysteresis: upper gradient threshold").range(0, 1e6);
    s.param<int>("aperture", 3, "Sobel kernel size").range(3, 7).choices({3, 5, 7});
    s.param<bool>("l2_gradient", false, "gradient magnitude by the L2 norm");
    s.rule("low <= high");
    kestrel::vision::DeviceParam::declare(s);
    s.reentrant();
  }
  void start() override { device_.start(context()); }
  void configure(const kestrel::Params& p) override {
    low_ = p.get<double>("low");
    high_ = p.get<double>("high");
    aperture_ = p.get<int>("aperture");
    l2_ = p.get<bool>("l2_gradient");
    device_.configure(p);
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    if (device_.opencl()) {
      kestrel::vision::check_8bit(*in, "canny");
      auto out = ctx.reuse<kestrel::Image>("edges");
      const int code = in->encoding == "bgr8" ? cv::COLOR_BGR2GRAY : cv::COLOR_RGB2GRAY;
      kestrel::vision::on_umat(ctx, in->mat, out->mat, [&](const cv::UMat& src, cv::UMat& dst) {
        if (src.channels() == 1) return cv::Canny(src, dst, low_, high_, aperture_, l2_);
        cv::UMat& gray = ctx.scratch<cv::UMat>(2);
        cv::cvtColor(src, gray, code);
        cv::Canny(gray, dst, low_, high_, aperture_, l2_);
      });
      out->encoding = "mono8";
      return ctx.emit("edges", std::move(out));
    }
    const cv::Mat& gray = kestrel::vision::gray_of(*in, ctx.scratch<cv::Mat>(), "canny");
    auto out = ctx.reuse<kestrel::Image>("edges");  // a frame of the same size keeps its block
    cv::Canny(gray, out->mat, low_, high_, aperture_, l2_);
    out->encoding = "mono8";
    ctx.emit("edges", std::move(out));
  }

 private:
  double low_ = 50, high_ = 150;
  int aperture_ = 3;
  bool l2_ = false;
  kestrel::vision::DeviceParam device_;
};

}  // namespace

KESTREL_NODE(Canny, "canny");
