#include <kestrel/plugin.hpp>
#include <kestrel/vision/gray.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// Smoothing before a threshold or an edge detector: Gaussian, median (salt-and-pepper noise)
// or bilateral (edges kept).
class Blur final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Smooths a frame, per channel, keeping its encoding. gaussian: a size x size kernel\n"
        "of standard deviation sigma (size 0: from sigma; sigma 0: from size). median: the\n"
        "median of each size x size neighbourhood. bilateral: neighbours weighted by\n"
        "distance (sigma) and by gray-level difference (sigma_color), over a disc of\n"
        "diameter size (0: from sigma). The border is mirrored.\n"
        "  {\"id\": \"smooth\", \"type\": \"blur\", \"inputs\": {\"image\": \"camera.image\"},\n"
        "   \"params\": {\"method\": \"median\", \"size\": 3}}");
    s.input<kestrel::Image>("image").doc("mono8, bgr8 or rgb8");
    s.output<kestrel::Image>("image").doc("the input's size and encoding");
    s.param("method", "gaussian", "the filter").choices({"gaussian", "median", "bilateral"});
    s.param<int>("size", 5, "kernel width in pixels, odd (gaussian, bilateral: 0 = from sigma)")
        .range(0, 99);
    s.param<double>("sigma", 0.0, "gaussian: standard deviation; bilateral: spatial one (px)")
        .range(0, 100);
    s.param<double>("sigma_color", 25.0, "bilateral: gray-level standard deviation").range(0, 255);
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override {
    const auto m = p.get<std::string>("method");
    method_ = m == "gaussian" ? kGauss : m == "median" ? kMedian : kBilateral;
    size_ = p.get<int>("size");
    sigma_ = p.get<double>("sigma");
    sigma_color_ = p.get<double>("sigma_color");
    auto fail = [](const std::string& why) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, why);
    };
    if (size_ % 2 == 0 && (size_ != 0 || method_ == kMedian)) {
      fail("size (" + std::to_string(size_) + ") must be odd" +
           (method_ == kMedian ? "" : " or 0"));
    }
    if (method_ != kMedian && size_ == 0 && sigma_ <= 0) {
      fail("size 0 takes the kernel from sigma, which is 0: set one of them");
    }
    if (method_ == kBilateral && (sigma_ <= 0 || sigma_color_ <= 0)) {
      fail("bilateral needs sigma and sigma_color above 0");
    }
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    kestrel::vision::check_8bit(*in, "blur");
    auto out = ctx.reuse<kestrel::Image>("image");  // a frame of the same size keeps its block
    if (method_ == kGauss) {
      cv::GaussianBlur(in->mat, out->mat, {size_, size_}, sigma_);
    } else if (method_ == kMedian) {
      cv::medianBlur(in->mat, out->mat, size_);
    } else {
      cv::bilateralFilter(in->mat, out->mat, size_, sigma_color_, sigma_);
    }
    out->encoding = in->encoding;
    ctx.emit("image", std::move(out));
  }

 private:
  enum Method { kGauss, kMedian, kBilateral };
  Method method_ = kGauss;
  int size_ = 5;
  double sigma_ = 0, sigma_color_ = 25;
};

}  // namespace

KESTREL_NODE(Blur, "blur");
