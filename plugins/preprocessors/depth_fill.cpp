#include <kestrel/plugin.hpp>
#include <kestrel/vision/stereo.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// Thesis Fig 3.6: "a morphology filter that can close the internal hole by applying erode
// after dilation. Then, the empty data is then corrected by replacing it with the
// surrounding one."
class DepthFill final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Fills the holes of a depth map (thesis Fig 3.6). First a morphological close\n"
        "(dilate, then erode) of inverse depth with a close_size ellipse: a hole smaller\n"
        "than the kernel takes the depth around it, and since the nearer surface wins the\n"
        "dilation, an obstacle never loses pixels to the background. Then each run of\n"
        "unknown pixels along a row, at most max_fill_px long, takes the farther of its two\n"
        "neighbours (only one at the border): the hole beside an object in a stereo map is\n"
        "background the other camera could not see. Metrics: invalid_before, invalid_after\n"
        "(fraction of unknown pixels, means over the frames so far).\n"
        "  {\"id\": \"fill\", \"type\": \"depth_fill\", \"inputs\": {\"depth\": \"depth.depth\"},\n"
        "   \"params\": {\"close_size\": 5, \"max_fill_px\": 48}}");
    s.input<kestrel::Depth>("depth").doc("metres; 0 unknown");
    s.output<kestrel::Depth>("depth").doc("the same, holes filled");
    s.param<int>("close_size", 5, "kernel of the close, pixels, odd; 1: no close").range(1, 51);
    s.param<int>("max_fill_px", 48, "longest run filled from its neighbours; 0: none")
        .range(0, 100000);
    s.rule("close_size is odd", {"close_size"},
           [](const kestrel::Params& p) { return p.get<int>("close_size") % 2 == 1; });
  }
  void configure(const kestrel::Params& p) override {
    int size = p.get<int>("close_size");
    kernel_ = cv::getStructuringElement(cv::MORPH_ELLIPSE, {size, size});
    max_fill_ = p.get<int>("max_fill_px");
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Depth>("depth");
    auto out = ctx.reuse<kestrel::Depth>("depth");
    const cv::Mat& z = in->metres;
    kestrel::vision::require_metres(z, "depth", ctx.header().seq);
    const double total = double(z.total());
    before_sum_ += 1.0 - known(z) / total;
    if (kernel_.rows > 1) {
      cv::divide(1.0, z, inverse_, CV_32F);  // 0 stays 0
      cv::patchNaNs(inverse_, 0);           // NaN is unknown too
      cv::morphologyEx(inverse_, inverse_, cv::MORPH_CLOSE, kernel_);
      cv::divide(1.0, inverse_, out->metres, CV_32F);
    } else {
      z.copyTo(out->metres);
    }
    if (max_fill_ > 0) fill_rows(out->metres);
    after_sum_ += 1.0 - known(out->metres) / total;
    ++frames_;
    ctx.metric("invalid_before", before_sum_ / double(frames_));
    ctx.metric("invalid_after", after_sum_ / double(frames_));
    ctx.emit("depth", std::move(out));
  }

 private:
  // Pixels of known depth: positive (0 and NaN are unknown).
  double known(const cv::Mat& z) {
    cv::compare(z, 0, known_, cv::CMP_GT);
    return double(cv::countNonZero(known_));
  }
  void fill_rows(cv::Mat& z) const {
    for (int y = 0; y < z.rows; ++y) {
      float* row = z.ptr<float>(y);
      for (int x = 0; x < z.cols;) {
        if (row[x] > 0) {
          ++x;
          continue;
        }
        int end = x;
        while (end < z.cols && !(row[end] > 0)) ++end;
        float left = x > 0 ? row[x - 1] : 0.0f, right = end < z.cols ? row[end] : 0.0f;
        float value = std::max(left, right);
        if (end - x <= max_fill_ && value > 0) std::fill(row + x, row + end, value);
        x = end;
      }
    }
  }

  cv::Mat kernel_;
  int max_fill_ = 48;
  cv::Mat inverse_, known_;  // a node's calls never overlap: members will do
  double before_sum_ = 0, after_sum_ = 0;
  std::int64_t frames_ = 0;
};

}  // namespace

KESTREL_NODE(DepthFill, "depth_fill");
