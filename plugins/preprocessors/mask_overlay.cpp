#include <kestrel/plugin.hpp>
#include <kestrel/vision/gray.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// What a segmentation found, drawn on the frame it came from: the picture a reviewer looks at
// beside segmentation_score's figures (thesis Fig 2.21's last panel, with the truth added).
class MaskOverlay final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Draws a predicted mask on its frame, dimmed so the colours stand out. Without `truth`\n"
        "the mask is red. With `truth`: hits (mask on a truth pixel) yellow, the rest of the\n"
        "mask red (false positives, and border pixels that a scoring tolerance may forgive),\n"
        "missed truth green.\n"
        "  {\"id\": \"show\", \"type\": \"mask_overlay\",\n"
        "   \"inputs\": {\"image\": \"camera.image\", \"mask\": \"seg.mask\",\n"
        "              \"truth\": \"camera.truth\"}}");
    s.input<kestrel::Image>("image").encodings({"mono8", "bgr8", "rgb8"});
    s.input<kestrel::Image>("mask").encodings({"mono8"}).doc(
        "non-zero: predicted; the frame's size");
    s.input<kestrel::Image>("truth").optional().encodings({"mono8"}).doc(
        "non-zero: true; the frame's size");
    s.output<kestrel::Image>("image").follows("image").encodings({"bgr8"}).doc("the frame's size");
    s.param<double>("dim", 0.6, "the frame's brightness under the colours").range(0, 1);
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override { dim_ = p.get<double>("dim"); }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    auto mask = ctx.input<kestrel::Image>("mask");
    auto truth = ctx.input<kestrel::Image>("truth");
    check_mask(*in, *mask, "mask");
    if (truth) check_mask(*in, *truth, "truth");
    auto out = ctx.reuse<kestrel::Image>("image");
    const cv::Mat& gray = kestrel::vision::gray_of(*in, ctx.scratch<cv::Mat>(), "mask_overlay");
    out->mat.create(in->mat.size(), CV_8UC3);
    const auto dim = static_cast<float>(dim_);
    for (int y = 0; y < gray.rows; ++y) {
      const unsigned char* g = gray.ptr<unsigned char>(y);
      const unsigned char* m = mask->mat.ptr<unsigned char>(y);
      const unsigned char* t = truth ? truth->mat.ptr<unsigned char>(y) : nullptr;
      auto* o = out->mat.ptr<cv::Vec3b>(y);
      for (int x = 0; x < gray.cols; ++x) {
        const bool p = m[x] != 0, q = t && t[x] != 0;
        if (p && q) {
          o[x] = {0, 255, 255};
        } else if (p) {
          o[x] = {0, 0, 255};
        } else if (q) {
          o[x] = {0, 255, 0};
        } else {
          auto v = static_cast<unsigned char>(static_cast<float>(g[x]) * dim);
          o[x] = {v, v, v};
        }
      }
    }
    out->encoding = "bgr8";
    ctx.emit("image", std::move(out));
  }

 private:
  static void check_mask(const kestrel::Image& frame, const kestrel::Image& m, const char* port) {
    if (m.mat.type() != CV_8UC1 || m.mat.size() != frame.mat.size()) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           std::string("mask_overlay: ") + port + " must be mono8 of the frame's " +
                               std::to_string(frame.mat.cols) + "x" +
                               std::to_string(frame.mat.rows) + ", not " + m.encoding + " " +
                               std::to_string(m.mat.cols) + "x" + std::to_string(m.mat.rows));
    }
  }
  double dim_ = 0.6;
};

}  // namespace

KESTREL_NODE(MaskOverlay, "mask_overlay");
