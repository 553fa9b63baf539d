#include <kestrel/plugin.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// Real image work for benchmarks: each call allocates its output frame, as vision nodes do.
class TestCv final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test OpenCV stage: gray (BGR to mono), blur (5x5 Gaussian) or otsu (threshold).\n"
        "  {\"id\": \"gray\", \"type\": \"test_cv\", \"inputs\": {\"image\": \"src.image\"},\n"
        "   \"params\": {\"op\": \"gray\"}}");
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("image");
    s.param("op", "gray", "the operation").choices({"gray", "blur", "otsu"});
  }
  void configure(const kestrel::Params& p) override { op_ = p.get<std::string>("op"); }
  void process(kestrel::Context& ctx) override {
    const cv::Mat& in = ctx.input<kestrel::Image>("image")->mat;
    kestrel::Image out;
    out.encoding = "mono8";
    if (op_ == "gray") {
      if (in.channels() == 3)
        cv::cvtColor(in, out.mat, cv::COLOR_BGR2GRAY);
      else
        out.mat = in.clone();
    } else if (op_ == "blur") {
      cv::GaussianBlur(in, out.mat, cv::Size(5, 5), 0);
    } else {
      cv::threshold(in, out.mat, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
    }
    ctx.emit("image", std::move(out));
  }

 private:
  std::string op_;
};

}  // namespace

KESTREL_NODE(TestCv, "test_cv");
