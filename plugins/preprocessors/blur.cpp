#include <kestrel/plugin.hpp>
#include <kestrel/vision/device.hpp>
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
        "diameter size (0: from sigma). The border is mirrored. device opencl: the same\n"
        "filter as OpenCV's OpenCL kernel on a cv::UMat (upload, filter, download); OpenCV\n"
        "4.6 has a median kernel for sizes 3 and 5 only, so a larger median is refused there.\n"
        "  {\"id\": \"smooth\", \"type\": \"blur\", \"inputs\": {\"image\": \"camera.image\"},\n"
        "   \"params\": {\"method\": \"median\", \"size\": 3}}");
    s.input<kestrel::Image>("image").encodings({"mono8", "bgr8", "rgb8"});
    s.output<kestrel::Image>("image").follows("image").doc("the input's size and encoding");
    s.param("method", "gaussian", "the filter").choices({"gaussian", "median", "bilateral"});
    s.param<int>("size", 5, "kernel width in pixels, odd (gaussian, bilateral: 0 = from sigma)")
        .range(0, 99);
    s.param<double>("sigma", 0.0, "gaussian: standard deviation; bilateral: spatial one (px)")
        .range(0, 100);
    s.param<double>("sigma_color", 25.0, "bilateral: gray-level standard deviation").range(0, 255);
    s.rule("size is odd, or 0 with gaussian and bilateral", {"size", "method"},
           [](const kestrel::Params& p) {
             const int size = p.get<int>("size");
             return size % 2 == 1 || (size == 0 && p.get<std::string>("method") != "median");
           });
    s.rule("size 0 takes the kernel from sigma: sigma > 0 then", {"size", "sigma", "method"},
           [](const kestrel::Params& p) {
             return p.get<std::string>("method") == "median" || p.get<int>("size") > 0 ||
                    p.get<double>("sigma") > 0;
           });
    s.rule("bilateral needs sigma > 0 and sigma_color > 0", {"sigma", "sigma_color", "method"},
           [](const kestrel::Params& p) {
             return p.get<std::string>("method") != "bilateral" ||
                    (p.get<double>("sigma") > 0 && p.get<double>("sigma_color") > 0);
           });
    kestrel::vision::DeviceParam::declare(
        s, {"method", "size"},
        [](const kestrel::Params& p) {
          return p.get<std::string>("method") == "median" && p.get<int>("size") > 5;
        },
        "median takes size 3 or 5 (OpenCV 4.6's OpenCL median kernels; larger ones run on "
        "the CPU)");
    s.reentrant();
  }
  void start() override { device_.start(context()); }
  void configure(const kestrel::Params& p) override {
    const auto m = p.get<std::string>("method");
    method_ = m == "gaussian" ? kGauss : m == "median" ? kMedian : kBilateral;
    size_ = p.get<int>("size");
    sigma_ = p.get<double>("sigma");
    sigma_color_ = p.get<double>("sigma_color");
    device_.configure(p, method_ != kMedian || size_ <= 5);
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    kestrel::vision::check_8bit(*in, "blur");
    auto out = ctx.reuse<kestrel::Image>("image");  // a frame of the same size keeps its block
    if (device_.opencl()) {
      kestrel::vision::on_umat(ctx, in->mat, out->mat,
                               [&](const cv::UMat& src, cv::UMat& dst) { filter(src, dst); });
    } else {
      filter(in->mat, out->mat);
    }
    out->encoding = in->encoding;
    ctx.emit("image", std::move(out));
  }

 private:
  // The same call on a cv::Mat (cpu) or a cv::UMat (opencl: OpenCV's OpenCL kernel).
  template <class M>
  void filter(const M& src, M& dst) const {
    if (method_ == kGauss) {
      cv::GaussianBlur(src, dst, {size_, size_}, sigma_);
    } else if (method_ == kMedian) {
      cv::medianBlur(src, dst, size_);
    } else {
      cv::bilateralFilter(src, dst, size_, sigma_color_, sigma_);
    }
  }

  enum Method { kGauss, kMedian, kBilateral };
  Method method_ = kGauss;
  int size_ = 5;
  double sigma_ = 0, sigma_color_ = 25;
  kestrel::vision::DeviceParam device_;
};

}  // namespace

KESTREL_NODE(Blur, "blur");
