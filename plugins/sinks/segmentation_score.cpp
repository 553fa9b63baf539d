#include <algorithm>
#include <filesystem>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/atomic_file.hpp>
#include <opencv2/imgproc.hpp>
#include <optional>

namespace {

namespace fs = std::filesystem;
using kestrel::ErrorCode;

// What one frame (or a run, summed) counts.
struct Counts {
  std::int64_t mask = 0;                // predicted pixels
  std::int64_t mask_hit = 0;            // predicted pixels within the tolerance of a truth pixel
  std::int64_t truth = 0;               // truth pixels
  std::int64_t truth_hit = 0;           // truth pixels within the tolerance of a predicted pixel
  std::int64_t distractor_fp = 0;       // false positives within the tolerance of a distractor
  std::int64_t distractor_objects = 0;  // distractor objects in the frame
  std::int64_t distractor_hit = 0;      // of them, objects with a false positive on them

  Counts& operator+=(const Counts& o) {
    mask += o.mask;
    mask_hit += o.mask_hit;
    truth += o.truth;
    truth_hit += o.truth_hit;
    distractor_fp += o.distractor_fp;
    distractor_objects += o.distractor_objects;
    distractor_hit += o.distractor_hit;
    return *this;
  }
  // A ratio with nothing to count is 1: nothing was got wrong.
  static double ratio(std::int64_t a, std::int64_t b) { return b ? double(a) / double(b) : 1.0; }
  double precision() const { return ratio(mask_hit, mask); }
  double recall() const { return ratio(truth_hit, truth); }
  double f1() const {
    if (!mask && !truth) return 1.0;
    double p = precision(), r = recall();
    return p + r > 0 ? 2 * p * r / (p + r) : 0.0;
  }
  std::int64_t false_positives() const { return mask - mask_hit; }
  double iou() const { return ratio(truth_hit, truth + false_positives()); }
};

// Pixel scores of a segmentation against the source's truth, with a tolerance: crack borders
// are a pixel wide and a mask a pixel off is not wrong.
class SegmentationScore final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Scores a mask against the truth mask, pixel by pixel with a tolerance (nonzero =\n"
        "set). Within tolerance_px means at a Euclidean distance <= tolerance_px. A predicted\n"
        "pixel is correct when a truth pixel is within tolerance_px; a truth pixel is found\n"
        "when a predicted pixel is. precision = correct / predicted, recall = found / truth,\n"
        "F1 their harmonic mean, IoU = found / (truth + predicted pixels not correct) (the\n"
        "plain IoU at tolerance 0). A ratio with a zero denominator is 1: a frame with empty\n"
        "truth and an empty mask scores 1 everywhere; empty truth and a nonempty mask: precision\n"
        "0, recall 1, F1 0, IoU 0; nonempty truth and an empty mask: precision 1, recall 0, F1\n"
        "0, IoU 0. With `distractors`: the false positives (predicted, not correct) within\n"
        "tolerance_px of a distractor pixel, as pixels, and the distractor objects they hit\n"
        "(8-connected components of the distractor mask grown by tolerance_px). Overall\n"
        "scores are computed from the counts summed over the run. Metrics: frames, precision,\n"
        "recall, f1, iou, f1_frame_mean, iou_frame_mean, mask_px, truth_px, false_positive_px,\n"
        "distractor_fp_px, distractor_objects, distractor_objects_hit; logged when the run\n"
        "ends. `file`: one JSON line per frame with the frame's scores and counts.\n"
        "  {\"id\": \"score\", \"type\": \"segmentation_score\",\n"
        "   \"inputs\": {\"mask\": \"seg.mask\", \"truth\": \"camera.truth\",\n"
        "              \"distractors\": \"camera.distractors\"}}");
    s.input<kestrel::Image>("mask").encodings({"mono8"}).doc("the predicted pixels");
    s.input<kestrel::Image>("truth").encodings({"mono8"}).doc("the true pixels, the mask's size");
    s.input<kestrel::Image>("distractors")
        .optional()
        .encodings({"mono8"})
        .doc("pixels of distractor objects, the mask's size");
    s.param<int>("tolerance_px", 2, "distance at which a pixel still matches").range(0, 50);
    s.param<fs::path>("file", fs::path(), "per-frame JSON lines (replaced); empty: none");
  }
  void configure(const kestrel::Params& p) override {
    tolerance_ = p.get<int>("tolerance_px");
    file_ = p.get<fs::path>("file");
    // The dilation kernel: a Euclidean disc, the offsets within tolerance_px of the centre.
    disc_.create(2 * tolerance_ + 1, 2 * tolerance_ + 1, CV_8U);
    for (int y = -tolerance_; y <= tolerance_; ++y) {
      for (int x = -tolerance_; x <= tolerance_; ++x) {
        disc_.at<uchar>(y + tolerance_, x + tolerance_) =
            x * x + y * y <= tolerance_ * tolerance_ ? 1 : 0;
      }
    }
  }
  void start() override {
    if (!file_.empty()) out_.emplace(file_);
  }
  void process(kestrel::Context& ctx) override {
    auto mask_in = ctx.input<kestrel::Image>("mask");
    auto truth_in = ctx.input<kestrel::Image>("truth");
    auto distractors_in = ctx.input<kestrel::Image>("distractors");
    const cv::Mat& mask = checked(*mask_in, "mask");
    const cv::Mat& truth = checked(*truth_in, "truth");
    const cv::Mat* distractors =
        distractors_in ? &checked(*distractors_in, "distractors") : nullptr;
    for (const cv::Mat* m : {&truth, distractors}) {
      if (m && m->size() != mask.size()) {
        throw kestrel::Error(ErrorCode::kNode, "frame " + std::to_string(ctx.header().seq) +
                                                   ": mask is " + text(mask.size()) +
                                                   ", truth / distractors " + text(m->size()));
      }
    }
    Counts c = score(mask, truth, distractors);
    total_ += c;
    ++frames_;
    f1_sum_ += c.f1();
    iou_sum_ += c.iou();
    if (out_) {
      nlohmann::json line = {{"seq", ctx.header().seq},
                             {"precision", c.precision()},
                             {"recall", c.recall()},
                             {"f1", c.f1()},
                             {"iou", c.iou()},
                             {"mask_px", c.mask},
                             {"truth_px", c.truth},
                             {"false_positive_px", c.false_positives()},
                             {"distractor_fp_px", c.distractor_fp},
                             {"distractor_objects", c.distractor_objects},
                             {"distractor_objects_hit", c.distractor_hit}};
      out_->write(line.dump() + "\n");
    }
    ctx.metric("frames", frames_);
    ctx.metric("precision", total_.precision());
    ctx.metric("recall", total_.recall());
    ctx.metric("f1", total_.f1());
    ctx.metric("iou", total_.iou());
    ctx.metric("f1_frame_mean", f1_sum_ / double(frames_));
    ctx.metric("iou_frame_mean", iou_sum_ / double(frames_));
    ctx.metric("mask_px", total_.mask);
    ctx.metric("truth_px", total_.truth);
    ctx.metric("false_positive_px", total_.false_positives());
    ctx.metric("distractor_fp_px", total_.distractor_fp);
    ctx.metric("distractor_objects", total_.distractor_objects);
    ctx.metric("distractor_objects_hit", total_.distractor_hit);
  }
  void stop() override {
    if (out_) {
      kestrel::vision::finish_run_file(*out_, context().run_failed(), context().log(), file_);
      out_.reset();
    }
    if (!frames_) return;
    char line[256];
    std::snprintf(line, sizeof line,
                  "precision %.4f recall %.4f F1 %.4f IoU %.4f over %lld frames (tolerance %d "
                  "px); false positives on distractors %lld px, %lld of %lld objects hit",
                  total_.precision(), total_.recall(), total_.f1(), total_.iou(),
                  static_cast<long long>(frames_), tolerance_,
                  static_cast<long long>(total_.distractor_fp),
                  static_cast<long long>(total_.distractor_hit),
                  static_cast<long long>(total_.distractor_objects));
    context().log().info(line);
  }

 private:
  static std::string text(cv::Size s) {
    return std::to_string(s.width) + "x" + std::to_string(s.height);
  }
  static const cv::Mat& checked(const kestrel::Image& image, const char* port) {
    if (image.mat.type() != CV_8UC1) {
      throw kestrel::Error(ErrorCode::kNode,
                           std::string(port) + " must be mono8 (one 8-bit channel), got " +
                               std::to_string(image.mat.channels()) + " channel(s) of depth " +
                               std::to_string(image.mat.depth()));
    }
    return image.mat;
  }
  // The pixels within the tolerance of a set pixel of `m`.
  void band(const cv::Mat& m, cv::Mat& out) {
    if (tolerance_ == 0) {
      cv::compare(m, 0, out, cv::CMP_GT);
    } else {
      cv::dilate(m, out, disc_);
    }
  }
  Counts score(const cv::Mat& mask_in, const cv::Mat& truth_in, const cv::Mat* distractors) {
    Counts c;
    // Any nonzero value is set: 0 / 255 from here on, so that AND means both.
    cv::compare(mask_in, 0, mask_, cv::CMP_GT);
    cv::compare(truth_in, 0, truth_, cv::CMP_GT);
    const cv::Mat &mask = mask_, &truth = truth_;
    band(truth, truth_band_);
    band(mask, mask_band_);
    c.mask = cv::countNonZero(mask);
    c.truth = cv::countNonZero(truth);
    cv::bitwise_and(mask, truth_band_, work_);
    c.mask_hit = cv::countNonZero(work_);
    cv::bitwise_and(truth, mask_band_, work_);
    c.truth_hit = cv::countNonZero(work_);
    if (!distractors) return c;
    // False positives: predicted pixels off the truth band.
    cv::compare(truth_band_, 0, work_, cv::CMP_EQ);
    cv::bitwise_and(work_, mask, fp_);
    band(*distractors, distractor_band_);
    int n = cv::connectedComponents(distractor_band_, labels_, 8, CV_32S);
    c.distractor_objects = n - 1;
    hit_.assign(std::size_t(n), 0);
    for (int y = 0; y < fp_.rows; ++y) {
      const uchar* f = fp_.ptr(y);
      const int* l = labels_.ptr<int>(y);
      for (int x = 0; x < fp_.cols; ++x) {
        if (f[x] && l[x]) {
          ++c.distractor_fp;
          hit_[std::size_t(l[x])] = 1;
        }
      }
    }
    for (int i = 1; i < n; ++i) c.distractor_hit += hit_[std::size_t(i)];
    return c;
  }

  int tolerance_ = 2;
  fs::path file_;
  std::optional<kestrel::vision::AtomicFile> out_;
  cv::Mat disc_, mask_, truth_, truth_band_, mask_band_, distractor_band_, work_, fp_, labels_;
  std::vector<char> hit_;
  Counts total_;
  std::int64_t frames_ = 0;
  double f1_sum_ = 0, iou_sum_ = 0;
};

}  // namespace

KESTREL_NODE(SegmentationScore, "segmentation_score");
