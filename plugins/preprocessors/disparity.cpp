#include <kestrel/plugin.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// Thesis ch. 3: the ZED matches its pair on its own processor; here the matching is a node,
// semi-global (Hirschmuller's SGBM, as OpenCV implements it) or block matching, every knob
// of OpenCV's exposed.
class Disparity final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Disparity of a rectified pair, in pixels (f32; 0 where unknown: no match, not\n"
        "unique, a speckle, the left border's num_disparities columns). algorithm sgbm:\n"
        "cv::StereoSGBM (mode sgbm: 5 directions, sgbm_3way: 3 and faster, hh: 8, hh4: 4),\n"
        "p1/p2 0 meaning OpenCV's advice 8 and 32 x channels x block_size^2. bm:\n"
        "cv::StereoBM, faster and with more holes. Colour views are matched in gray. The\n"
        "pair must be rectified (the same row in both views): `stereo` or `synthetic_stereo`.\n"
        "  {\"id\": \"disparity\", \"type\": \"disparity\",\n"
        "   \"inputs\": {\"left\": \"camera.left\", \"right\": \"camera.right\"},\n"
        "   \"params\": {\"num_disparities\": 64, \"block_size\": 5}}");
    s.input<kestrel::Image>("left").encodings({"mono8", "bgr8"});
    s.input<kestrel::Image>("right").encodings({"mono8", "bgr8"});
    s.output<kestrel::Image>("disparity").follows("left").encodings({"f32"}).doc(
        "pixels, the left view's");
    s.param("algorithm", "sgbm", "matcher").choices({"sgbm", "bm"});
    s.param("mode", "sgbm_3way", "sgbm: paths aggregated")
        .choices({"sgbm", "sgbm_3way", "hh", "hh4"});
    s.param<int>("min_disparity", 0, "smallest disparity searched").range(-256, 256);
    s.param<int>("num_disparities", 64, "disparities searched, a multiple of 16").range(16, 512);
    s.param<int>("block_size", 5, "matched block side, odd (bm: 5 or more)").range(1, 51);
    s.param<int>("p1", 0, "sgbm: penalty of a disparity change by 1; 0: 8 x cn x bs^2")
        .range(0, 100000);
    s.param<int>("p2", 0, "sgbm: penalty of a larger change; 0: 32 x cn x bs^2")
        .range(0, 1000000);
    s.param<int>("uniqueness", 10, "margin (%) the best match must win by").range(0, 100);
    s.param<int>("speckle_window", 100, "largest speckle removed, pixels; 0: off")
        .range(0, 100000);
    s.param<int>("speckle_range", 2, "disparity spread within a speckle").range(0, 64);
    s.param<int>("disp12_max_diff", 1, "left-right check tolerance; -1: off").range(-1, 256);
    s.param<int>("pre_filter_cap", 31, "clip of the prefiltered image").range(1, 63);
    s.param<int>("texture_threshold", 10, "bm: least texture of a matched block")
        .range(0, 100000);
    s.rule("num_disparities is a multiple of 16", {"num_disparities"},
           [](const kestrel::Params& p) { return p.get<int>("num_disparities") % 16 == 0; });
    s.rule("block_size is odd (and at least 5 with bm)", {"block_size", "algorithm"},
           [](const kestrel::Params& p) {
             int b = p.get<int>("block_size");
             return b % 2 == 1 && (p.get<std::string>("algorithm") != "bm" || b >= 5);
           });
  }

  void configure(const kestrel::Params& p) override {
    const int block = p.get<int>("block_size");
    min_disparity_ = p.get<int>("min_disparity");
    if (p.get<std::string>("algorithm") == "bm") {
      auto bm = cv::StereoBM::create(p.get<int>("num_disparities"), block);
      bm->setMinDisparity(min_disparity_);
      bm->setUniquenessRatio(p.get<int>("uniqueness"));
      bm->setSpeckleWindowSize(p.get<int>("speckle_window"));
      bm->setSpeckleRange(p.get<int>("speckle_range"));
      bm->setDisp12MaxDiff(p.get<int>("disp12_max_diff"));
      bm->setPreFilterCap(p.get<int>("pre_filter_cap"));
      bm->setTextureThreshold(p.get<int>("texture_threshold"));
      matcher_ = bm;
      return;
    }
    const std::string mode = p.get<std::string>("mode");
    int p1 = p.get<int>("p1"), p2 = p.get<int>("p2");
    auto sgbm = cv::StereoSGBM::create(
        min_disparity_, p.get<int>("num_disparities"), block, p1 ? p1 : 8 * block * block,
        p2 ? p2 : 32 * block * block, p.get<int>("disp12_max_diff"), p.get<int>("pre_filter_cap"),
        p.get<int>("uniqueness"), p.get<int>("speckle_window"), p.get<int>("speckle_range"),
        mode == "sgbm"        ? cv::StereoSGBM::MODE_SGBM
        : mode == "sgbm_3way" ? cv::StereoSGBM::MODE_SGBM_3WAY
        : mode == "hh"        ? cv::StereoSGBM::MODE_HH
                              : cv::StereoSGBM::MODE_HH4);
    matcher_ = sgbm;
  }

  void process(kestrel::Context& ctx) override {
    auto left = ctx.input<kestrel::Image>("left");
    auto right = ctx.input<kestrel::Image>("right");
    if (left->mat.size() != right->mat.size()) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           "frame " + std::to_string(ctx.header().seq) + ": left view is " +
                               std::to_string(left->mat.cols) + "x" +
                               std::to_string(left->mat.rows) + ", right view " +
                               std::to_string(right->mat.cols) + "x" +
                               std::to_string(right->mat.rows) + ": a pair has one size");
    }
    const cv::Mat& l = gray(*left, left_gray_);
    const cv::Mat& r = gray(*right, right_gray_);
    matcher_->compute(l, r, raw_);
    auto out = ctx.reuse<kestrel::Image>("disparity");
    // Fixed point, 4 fractional bits; what is not matched is below min_disparity. No depth
    // has a disparity of 0 or less: those are unknown too.
    raw_.convertTo(out->mat, CV_32F, 1.0 / static_cast<int>(cv::StereoMatcher::DISP_SCALE));
    cv::threshold(out->mat, out->mat, 1e-3, 0, cv::THRESH_TOZERO);
    out->encoding = "f32";
    ctx.emit("disparity", std::move(out));
  }

 private:
  static const cv::Mat& gray(const kestrel::Image& in, cv::Mat& buffer) {
    if (in.mat.channels() == 1) return in.mat;
    cv::cvtColor(in.mat, buffer, cv::COLOR_BGR2GRAY);
    return buffer;
  }

  cv::Ptr<cv::StereoMatcher> matcher_;
  int min_disparity_ = 0;
  cv::Mat left_gray_, right_gray_, raw_;  // a node's calls never overlap: members will do
};

}  // namespace

KESTREL_NODE(Disparity, "disparity");
