#include <algorithm>
#include <filesystem>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/atomic_file.hpp>
#include <kestrel/vision/geometry.hpp>
#include <optional>

namespace {

namespace fs = std::filesystem;

// Thesis §2.4's detections scored as a detector is: by boxes matched to the truth.
class DetectionScore final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Scores detections against true boxes. Per frame, detections are taken best score\n"
        "first and each is matched to the unmatched true box it overlaps most, when that\n"
        "overlap (intersection over union) is at least iou; a matched detection is a true\n"
        "positive, an unmatched one a false positive, an unmatched true box a miss. With\n"
        "`label` >= 0 only detections of that label count. precision = TP / detections,\n"
        "recall = TP / true boxes (1 where the denominator is 0), f1, mean_iou = the mean\n"
        "overlap of the matched pairs; totals over the run. Metrics: frames, precision,\n"
        "recall, f1, mean_iou, true_positives, false_positives, misses; logged when the run\n"
        "ends. `file`: one JSON line per frame with its counts.\n"
        "  {\"id\": \"score\", \"type\": \"detection_score\",\n"
        "   \"inputs\": {\"detections\": \"cnn.detections\", \"truth\": \"camera.truth\"},\n"
        "   \"params\": {\"iou\": 0.5}}");
    s.input<kestrel::Detections>("detections").doc("what a detector found");
    s.input<kestrel::Detections>("truth").doc("the true boxes of the same frame");
    s.param<double>("iou", 0.5, "least intersection over union of a match").range(0.01, 1);
    s.param<int>("label", -1, "only detections of this label; -1: all").range(-1, 1 << 20);
    s.param<fs::path>("file", fs::path(), "per-frame JSON lines (replaced); empty: none");
  }

  void configure(const kestrel::Params& p) override {
    min_iou_ = p.get<double>("iou");
    label_ = p.get<int>("label");
    file_ = p.get<fs::path>("file");
  }

  void start() override {
    if (!file_.empty()) out_.emplace(file_);
  }

  void process(kestrel::Context& ctx) override {
    auto found = ctx.input<kestrel::Detections>("detections");
    auto truth = ctx.input<kestrel::Detections>("truth");
    order_.clear();
    for (std::size_t i = 0; i < found->items.size(); ++i) {
      if (label_ < 0 || found->items[i].label == label_) order_.push_back(i);
    }
    std::stable_sort(order_.begin(), order_.end(), [&](std::size_t a, std::size_t b) {
      return found->items[a].score > found->items[b].score;
    });
    taken_.assign(truth->items.size(), false);
    std::int64_t tp = 0;
    double overlap = 0;
    for (std::size_t i : order_) {
      int best = -1;
      double best_iou = min_iou_;
      for (std::size_t t = 0; t < truth->items.size(); ++t) {
        if (taken_[t]) continue;
        const double o = kestrel::vision::iou(found->items[i].box, truth->items[t].box);
        if (o >= best_iou) best_iou = o, best = int(t);
      }
      if (best >= 0) {
        taken_[std::size_t(best)] = true;
        ++tp;
        overlap += best_iou;
      }
    }
    const auto detections = std::int64_t(order_.size());
    const auto truths = std::int64_t(truth->items.size());
    ++frames_;
    tp_ += tp;
    fp_ += detections - tp;
    misses_ += truths - tp;
    overlap_ += overlap;
    if (out_) {
      nlohmann::json line = {{"seq", ctx.header().seq},  {"detections", detections},
                             {"truth", truths},          {"true_positives", tp},
                             {"false_positives", detections - tp}, {"misses", truths - tp}};
      out_->write(line.dump() + "\n");
    }
    ctx.metric("frames", frames_);
    ctx.metric("precision", precision());
    ctx.metric("recall", recall());
    ctx.metric("f1", f1());
    ctx.metric("mean_iou", tp_ ? overlap_ / double(tp_) : 0.0);
    ctx.metric("true_positives", tp_);
    ctx.metric("false_positives", fp_);
    ctx.metric("misses", misses_);
  }

  void stop() override {
    if (out_) {
      kestrel::vision::finish_run_file(*out_, context().run_failed(), context().log(), file_);
      out_.reset();
    }
    if (!frames_) return;
    char line[256];
    std::snprintf(line, sizeof line,
                  "precision %.4f recall %.4f F1 %.4f mean IoU %.3f over %lld frames (%lld true "
                  "positives, %lld false positives, %lld misses; iou >= %.2f)",
                  precision(), recall(), f1(), tp_ ? overlap_ / double(tp_) : 0.0,
                  static_cast<long long>(frames_), static_cast<long long>(tp_),
                  static_cast<long long>(fp_), static_cast<long long>(misses_), min_iou_);
    context().log().info(line);
  }

 private:
  double precision() const { return tp_ + fp_ ? double(tp_) / double(tp_ + fp_) : 1.0; }
  double recall() const { return tp_ + misses_ ? double(tp_) / double(tp_ + misses_) : 1.0; }
  double f1() const {
    const double p = precision(), r = recall();
    return p + r > 0 ? 2 * p * r / (p + r) : 0.0;
  }

  double min_iou_ = 0.5;
  int label_ = -1;
  fs::path file_;
  std::optional<kestrel::vision::AtomicFile> out_;
  std::vector<std::size_t> order_;
  std::vector<bool> taken_;
  std::int64_t frames_ = 0, tp_ = 0, fp_ = 0, misses_ = 0;
  double overlap_ = 0;
};

}  // namespace

KESTREL_NODE(DetectionScore, "detection_score");
