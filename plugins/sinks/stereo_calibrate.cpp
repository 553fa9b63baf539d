#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/atomic_file.hpp>
#include <kestrel/vision/stereo.hpp>
#include <kestrel/vision/stereo_calibration.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

namespace {

namespace fs = std::filesystem;

// Thesis ch. 3: the stereo rig calibrated from chessboard pairs (Zhang's method per camera,
// then the rig's rotation and translation), as OpenCV's stereo_calib sample does.
class StereoCalibrate final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Calibrates a stereo rig from views of a chessboard, pair by pair.\n"
        "Per pair: the board's inner corners (cv::findChessboardCorners, refined by\n"
        "cv::cornerSubPix) in both images; a pair where either side misses the board is\n"
        "skipped and counted. When the run ends: cv::calibrateCamera for each camera, then\n"
        "cv::stereoCalibrate with the intrinsics fixed, and `output` is written\n"
        "(kestrel/vision/stereo_calibration.hpp: image_width, image_height, K1, D1, K2, D2,\n"
        "R, T in metres, rms; YAML, or XML/JSON by extension), replaced whole, and not at\n"
        "all when the run failed or fewer than min_pairs pairs were usable. With `truth`\n"
        "wired (synthetic_chessboard) the errors of the focal length and the baseline are\n"
        "published too. Metrics: pairs_seen, pairs_used, rms, left_rms, right_rms (pixels),\n"
        "focal_px, baseline_m, focal_error, baseline_error (relative: -0.01 is 1% short).\n"
        "  {\"id\": \"calibrate\", \"type\": \"stereo_calibrate\",\n"
        "   \"inputs\": {\"left\": \"rig.left\", \"right\": \"rig.right\"},\n"
        "   \"params\": {\"board\": [9, 6], \"square_m\": 0.05, \"output\": \"rig.yml\"}}");
    s.input<kestrel::Image>("left")
        .encodings({"bgr8", "mono8"})
        .doc("the left camera's view, unrectified");
    s.input<kestrel::Image>("right")
        .encodings({"bgr8", "mono8"})
        .doc("the right camera's view of the same instant, same size");
    s.input<kestrel::vision::StereoCamera>("truth").optional().latest().doc(
        "the rig's true focal length and baseline, to score the calibration against");
    s.param<std::vector<double>>("board", {9.0, 6.0}, "inner corners [cols, rows]").range(2, 40);
    // No default: a wrong square size scales the baseline, silently.
    s.param<double>("square_m", 0.0, "side of a board square, metres (T comes out in metres)")
        .range(0.001, 1)
        .required();
    s.param<std::filesystem::path>("output", std::filesystem::path(), "calibration file to write")
        .required();
    s.param<int>("min_pairs", 10, "fewest usable pairs to calibrate from").range(3, 100000);
  }
  void configure(const kestrel::Params& p) override {
    auto board = p.get<std::vector<double>>("board");
    if (board.size() != 2 || board[0] != std::floor(board[0]) || board[1] != std::floor(board[1])) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           "board takes [cols, rows], two whole numbers of inner corners");
    }
    board_ = {int(board[0]), int(board[1])};
    square_ = p.get<double>("square_m");
    output_ = p.get<std::filesystem::path>("output");
    min_pairs_ = p.get<int>("min_pairs");
    if (output_.empty()) throw kestrel::Error(kestrel::ErrorCode::kParam, "output is required");
  }
  void process(kestrel::Context& ctx) override {
    auto left = ctx.input<kestrel::Image>("left");
    auto right = ctx.input<kestrel::Image>("right");
    if (auto t = ctx.input<kestrel::vision::StereoCamera>("truth")) truth_ = *t;
    const std::string pair = "pair " + std::to_string(seen_);
    if (left->mat.size() != right->mat.size()) {
      throw kestrel::Error(kestrel::ErrorCode::kNode, pair + ": left is " + text(left->mat.size()) +
                                                          ", right is " + text(right->mat.size()));
    }
    if (seen_ == 0) size_ = left->mat.size();
    if (left->mat.size() != size_) {
      throw kestrel::Error(kestrel::ErrorCode::kNode, pair + " is " + text(left->mat.size()) +
                                                          ", the first pair was " + text(size_));
    }
    ++seen_;
    if (corners(*left, l_) && corners(*right, r_)) {
      // A board of even x odd corners looks the same turned half a turn, and the detector
      // may number one view's corners from the other end: in a rig of near-parallel cameras
      // the first-to-last corner vectors of the two views then point opposite ways.
      if ((l_.back() - l_.front()).dot(r_.back() - r_.front()) < 0) {
        std::reverse(r_.begin(), r_.end());
      }
      left_.push_back(l_);
      right_.push_back(r_);
    } else {
      ctx.log().debug(pair + ": the board was not found in both images; skipped");
    }
    ctx.metric("pairs_seen", seen_);
    ctx.metric("pairs_used", left_.size());
  }
  void stop() override {
    // A calibration from what a failed run delivered must not replace a good one.
    if (context().run_failed()) {
      kestrel::vision::log_discarded(context().log(), output_);
      return;
    }
    const int used = int(left_.size());
    if (used < min_pairs_) {
      throw kestrel::Error(
          kestrel::ErrorCode::kNode,
          "only " + std::to_string(used) + " of " + std::to_string(seen_) +
              " pairs showed the board (" + std::to_string(board_.width) + "x" +
              std::to_string(board_.height) + " inner corners) in both images; min_pairs is " +
              std::to_string(min_pairs_) + ": '" + output_.string() + "' not written");
    }
    std::vector<cv::Point3f> board;
    for (int i = 0; i < board_.height; ++i) {
      for (int j = 0; j < board_.width; ++j) {
        board.emplace_back(float(j * square_), float(i * square_), 0.0f);
      }
    }
    std::vector<std::vector<cv::Point3f>> object(std::size_t(used), board);
    kestrel::vision::StereoCalibration c;
    c.image_size = size_;
    const cv::TermCriteria until(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 100, 1e-10);
    double left_rms = 0, right_rms = 0, rms = 0;
    try {
      // k3 fixed at 0: a few dozen views of a board that fills part of the image do not
      // determine the sixth-order term, which then trades against k1 and k2 (and the
      // focal length) instead of modelling the lens.
      std::vector<cv::Mat> rvecs, tvecs;
      left_rms = cv::calibrateCamera(object, left_, size_, c.K1, c.D1, rvecs, tvecs,
                                     cv::CALIB_FIX_K3, until);
      right_rms = cv::calibrateCamera(object, right_, size_, c.K2, c.D2, rvecs, tvecs,
                                      cv::CALIB_FIX_K3, until);
      // CALIB_FIX_INTRINSIC: each camera's intrinsics come from its own calibration above,
      // and stereoCalibrate estimates only R and T. Refining all parameters jointly (OpenCV
      // sample's flags) has 15 more unknowns over the same pairs, and with few of them the
      // focal lengths and the baseline trade against each other: the baseline is what a
      // depth map scales with, so it is estimated with the intrinsics held.
      cv::Mat e, f;
      rms = cv::stereoCalibrate(object, left_, right_, c.K1, c.D1, c.K2, c.D2, size_, c.R, c.T, e,
                                f, cv::CALIB_FIX_INTRINSIC, until);
    } catch (const cv::Exception& e) {
      throw kestrel::Error(kestrel::ErrorCode::kNode, "calibration failed: " + e.err + "; '" +
                                                          output_.string() + "' not written");
    }
    c.rms = rms;
    auto& ctx = context();
    const double focal = c.K1.at<double>(0, 0), baseline = c.baseline_m();
    ctx.metric("rms", rms);
    ctx.metric("left_rms", left_rms);
    ctx.metric("right_rms", right_rms);
    ctx.metric("focal_px", focal);
    ctx.metric("baseline_m", baseline);
    std::string scored;
    if (truth_.focal_px > 0 && truth_.baseline_m > 0) {
      const double fe = focal / truth_.focal_px - 1, be = baseline / truth_.baseline_m - 1;
      ctx.metric("focal_error", fe);
      ctx.metric("baseline_error", be);
      scored = " (truth " + std::to_string(truth_.focal_px) + " px, " +
               std::to_string(truth_.baseline_m) + " m: " + percent(fe) + ", " + percent(be) + ")";
    }
    kestrel::vision::save_stereo_calibration(output_, c);
    ctx.log().info(std::to_string(used) + " of " + std::to_string(seen_) + " pairs, rms " +
                   std::to_string(rms) + " px (left " + std::to_string(left_rms) + ", right " +
                   std::to_string(right_rms) + "), focal " + std::to_string(focal) +
                   " px, baseline " + std::to_string(baseline) + " m" + scored + " -> " +
                   output_.string());
  }

 private:
  static std::string text(cv::Size s) {
    return std::to_string(s.width) + "x" + std::to_string(s.height);
  }
  static std::string percent(double e) {
    char b[32];
    std::snprintf(b, sizeof b, "%+.2f%%", 100 * e);
    return b;
  }
  // The board's inner corners in `image`, refined to subpixel; false when not all found.
  bool corners(const kestrel::Image& image, std::vector<cv::Point2f>& out) {
    cv::Mat gray = image.mat;  // mono8: read in place
    if (image.mat.channels() == 3) {
      cv::cvtColor(image.mat, gray_, cv::COLOR_BGR2GRAY);
      gray = gray_;
    }
    // The classic detector on a global threshold first (about 10 ms here, found or not, on
    // a 672x376 view); where it misses (a small or steep board), the sector-based one
    // (findChessboardCornersSB, 0.2-0.4 s found or not). Not the classic detector's adaptive
    // threshold: on a view with a plain noisy background it took 17-20 s to fail here, and
    // CALIB_CB_FAST_CHECK missed boards of squares under ~12 px in every other view.
    if (!cv::findChessboardCorners(gray, board_, out, cv::CALIB_CB_NORMALIZE_IMAGE) &&
        !cv::findChessboardCornersSB(gray, board_, out, cv::CALIB_CB_NORMALIZE_IMAGE)) {
      return false;
    }
    // The refinement window must not reach the next corner: under half the smallest
    // spacing between neighbours, at most OpenCV sample's 11.
    float spacing = 1e9f;
    for (int i = 0; i < board_.height; ++i) {
      for (int j = 0; j + 1 < board_.width; ++j) {
        const auto& a = out[std::size_t(i * board_.width + j)];
        spacing =
            std::min(spacing, float(cv::norm(out[std::size_t(i * board_.width + j + 1)] - a)));
      }
    }
    const int half = std::clamp(int(spacing * 0.4f), 2, 11);
    cv::cornerSubPix(gray, out, cv::Size(half, half), cv::Size(-1, -1),
                     cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 40, 0.001));
    return true;
  }

  cv::Size board_, size_;
  double square_ = 0.05;
  fs::path output_;
  int min_pairs_ = 10;
  std::int64_t seen_ = 0;
  std::vector<std::vector<cv::Point2f>> left_, right_;
  std::vector<cv::Point2f> l_, r_;  // this pair's corners
  cv::Mat gray_;                    // bgr8: the view converted
  kestrel::vision::StereoCamera truth_;
};

}  // namespace

KESTREL_NODE(StereoCalibrate, "stereo_calibrate");
