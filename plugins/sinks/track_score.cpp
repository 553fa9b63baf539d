#include <algorithm>
#include <array>
#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/scores.hpp>
#include <vector>

namespace {

// How well a tracking mission did, against the simulator's ground truth.
class TrackScore final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Scores tracking against ground truth, frame by frame. The cap is in view when the\n"
        "centre of its true box lies inside the frame. Centre error: distance in pixels from\n"
        "the true cap centre to the frame centre (what the vehicle tries to null), over the\n"
        "frames after the first settle_frames. A detection (first item of `detections`) is\n"
        "correct when its centre is within match_px of the true centre; precision = correct /\n"
        "detections, recall = correct / frames with the cap in view. Metrics: frames,\n"
        "in_view_fraction, center_error_mean_px, center_error_p95_px, precision, recall,\n"
        "target_error_mean_px (detection to truth, correct ones); logged when the run ends.\n"
        "  {\"id\": \"score\", \"type\": \"track_score\",\n"
        "   \"inputs\": {\"detections\": \"glvq.detections\", \"truth\": \"camera.truth\"}}");
    s.input<kestrel::Detections>("detections").doc("tracked target first");
    s.input<kestrel::Detections>("truth").doc("the true box, first item");
    s.param<int>("settle_frames", 30, "frames left out of the centre error").range(0, 1000000);
    s.param<double>("match_px", 12.0, "largest error of a correct detection").range(0, 10000);
  }
  void configure(const kestrel::Params& p) override {
    settle_ = p.get<int>("settle_frames");
    match_ = p.get<double>("match_px");
  }
  void process(kestrel::Context& ctx) override {
    auto dets = ctx.input<kestrel::Detections>("detections");
    auto truth = ctx.input<kestrel::Detections>("truth");
    if (truth->items.empty()) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           "frame " + std::to_string(ctx.header().seq) + " has no ground truth");
    }
    auto centre = [](const cv::Rect2f& b) {
      return cv::Point2d(b.x + b.width / 2.0, b.y + b.height / 2.0);
    };
    cv::Point2d t = centre(truth->items.front().box);
    cv::Size f = truth->frame_size;
    bool in_view = t.x >= 0 && t.y >= 0 && t.x < f.width && t.y < f.height;
    ++frames_;
    in_view_ += in_view;
    if (frames_ > settle_) {
      double e = std::hypot(t.x - f.width / 2.0, t.y - f.height / 2.0);
      error_sum_ += e;
      ++errors_;
      ++histogram_[std::min(histogram_.size() - 1, std::size_t(e / kBin))];
    }
    if (!dets->items.empty()) {
      ++detections_;
      cv::Point2d d = centre(dets->items.front().box);
      double e = std::hypot(d.x - t.x, d.y - t.y);
      if (in_view && e <= match_) {
        ++correct_;
        target_error_sum_ += e;
      }
    }
    kestrel::vision::publish_scores(ctx, metrics());
  }
  void stop() override {
    if (frames_) kestrel::vision::log_scores(context(), metrics());
  }

 private:
  // The metrics so far, in name order. Numbers only, so building them allocates nothing and
  // publishing them every frame costs no allocation either.
  std::array<kestrel::vision::ScoreMetric, 7> metrics() const {
    // p95 from a histogram of 0.25 px bins (the upper edge of the bin holding it), so a long
    // run costs no more per frame than a short one.
    double mean = errors_ ? error_sum_ / double(errors_) : 0, p95 = 0;
    std::int64_t rank = std::int64_t(std::ceil(0.95 * double(errors_))), seen = 0;
    for (std::size_t b = 0; errors_ && b < histogram_.size(); ++b) {
      seen += histogram_[b];
      if (seen >= rank) {
        p95 = double(b + 1) * kBin;
        break;
      }
    }
    return {{{"center_error_mean_px", mean},
             {"center_error_p95_px", p95},
             {"frames", frames_},
             {"in_view_fraction", double(in_view_) / double(frames_)},
             {"precision", detections_ ? double(correct_) / double(detections_) : 0.0},
             {"recall", in_view_ ? double(correct_) / double(in_view_) : 0.0},
             {"target_error_mean_px", correct_ ? target_error_sum_ / double(correct_) : 0.0}}};
  }
  static constexpr double kBin = 0.25;
  int settle_ = 30;
  double match_ = 12;
  std::int64_t frames_ = 0, in_view_ = 0, detections_ = 0, correct_ = 0;
  double target_error_sum_ = 0;
  std::int64_t errors_ = 0;
  double error_sum_ = 0;
  std::vector<std::int64_t> histogram_ = std::vector<std::int64_t>(16384);
};

}  // namespace

KESTREL_NODE(TrackScore, "track_score");
