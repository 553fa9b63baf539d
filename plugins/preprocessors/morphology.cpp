#include <kestrel/plugin.hpp>
#include <kestrel/vision/device.hpp>
#include <kestrel/vision/gray.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// Thesis §2.3, Table 2.5 steps 1 and 3 (erode; erode and dilate) as a node of its own, with
// the rest of OpenCV's morphology beside them.
class Morphology final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Grey-level morphology (cv::morphologyEx) with a size x size kernel of `shape`, the\n"
        "operation repeated `iterations` times (open: that many erosions, then as many\n"
        "dilations). Colour frames are filtered per channel and keep their encoding.\n"
        "Pixels beyond the border are neutral (they never win a min or a max). device\n"
        "opencl: the same operation as OpenCV's OpenCL kernels on a cv::UMat.\n"
        "  {\"id\": \"open\", \"type\": \"morphology\", \"inputs\": {\"image\": \"gray.image\"},\n"
        "   \"params\": {\"op\": \"open\", \"shape\": \"ellipse\", \"size\": 5}}");
    s.input<kestrel::Image>("image").encodings({"mono8", "bgr8", "rgb8"});
    s.output<kestrel::Image>("image").follows("image").doc("the input's size and encoding");
    s.param("op", "erode",
            "erode (min), dilate (max), open, close, tophat (image - open),\n"
            "blackhat (close - image), gradient (dilate - erode)")
        .choices({"erode", "dilate", "open", "close", "tophat", "blackhat", "gradient"});
    s.param("shape", "rect", "kernel shape").choices({"rect", "ellipse", "cross"});
    s.param<int>("size", 3, "kernel width and height in pixels, odd").range(1, 99);
    s.param<int>("iterations", 1, "times the operation is applied").range(1, 100);
    kestrel::vision::DeviceParam::declare(s);
    s.reentrant();
  }
  void start() override { device_.start(context()); }
  void configure(const kestrel::Params& p) override {
    const int size = p.get<int>("size");
    if (size % 2 == 0) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, "size (" + std::to_string(size) +
                                                           ") must be odd: the kernel's "
                                                           "centre is the pixel it writes");
    }
    const auto op = p.get<std::string>("op");
    op_ = op == "erode"      ? cv::MORPH_ERODE
          : op == "dilate"   ? cv::MORPH_DILATE
          : op == "open"     ? cv::MORPH_OPEN
          : op == "close"    ? cv::MORPH_CLOSE
          : op == "tophat"   ? cv::MORPH_TOPHAT
          : op == "blackhat" ? cv::MORPH_BLACKHAT
                             : cv::MORPH_GRADIENT;
    const auto shape = p.get<std::string>("shape");
    kernel_ = cv::getStructuringElement(shape == "rect"      ? cv::MORPH_RECT
                                        : shape == "ellipse" ? cv::MORPH_ELLIPSE
                                                             : cv::MORPH_CROSS,
                                        {size, size});
    iterations_ = p.get<int>("iterations");
    device_.configure(p);
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    kestrel::vision::check_8bit(*in, "morphology");
    auto out = ctx.reuse<kestrel::Image>("image");  // a frame of the same size keeps its block
    if (device_.opencl()) {
      kestrel::vision::on_umat(ctx, in->mat, out->mat, [&](const cv::UMat& src, cv::UMat& dst) {
        cv::morphologyEx(src, dst, op_, kernel_, {-1, -1}, iterations_);
      });
    } else {
      cv::morphologyEx(in->mat, out->mat, op_, kernel_, {-1, -1}, iterations_);
    }
    out->encoding = in->encoding;
    ctx.emit("image", std::move(out));
  }

 private:
  int op_ = cv::MORPH_ERODE, iterations_ = 1;
  cv::Mat kernel_;  // made in configure, only read after
  kestrel::vision::DeviceParam device_;
};

}  // namespace

KESTREL_NODE(Morphology, "morphology");
