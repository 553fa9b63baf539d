#include <algorithm>
#include <array>
#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/stereo.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

namespace {

using kestrel::vision::DepthObject;

// Thesis Fig 3.6, right: "histogram with inside of object contour area and the most numerous
// values are chosen to decide depth of object". The objects are the depth map's connected
// surfaces, cut where depth jumps.
class ObjectDepth final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Objects of a depth map and the depth of each. A surface is a 4-connected region\n"
        "whose neighbouring pixels differ in depth by less than step_tolerance (relative),\n"
        "among the known pixels within [min_depth_m, max_depth_m]; with camera_height_m set,\n"
        "pixels less than ground_margin_m above the floor (a level camera at that height)\n"
        "are left out, so the floor is no object. Regions of min_pixels or more become\n"
        "objects: the outer contour, its box, and the depth: the mode of a histogram of the\n"
        "known depths inside the contour (bins bin_width wide, relative), refined as the\n"
        "mean of the values in the mode's bin and its neighbours. x_m is the box centre's\n"
        "lateral offset at that depth. Objects are sorted nearest first. With `truth` (a\n"
        "true depth map) wired, each object's true depth is the same mode of the truth over the\n"
        "same pixels; metrics depth_rel_error_median and _p90 (|depth - true| / true, over the\n"
        "objects so far whose true depth lies in truth_range_m) and scored.\n"
        "  {\"id\": \"objects\", \"type\": \"object_depth\",\n"
        "   \"inputs\": {\"depth\": \"fill.depth\", \"camera\": \"camera.camera\"},\n"
        "   \"params\": {\"camera_height_m\": 1.0, \"max_depth_m\": 12}}");
    s.input<kestrel::Depth>("depth").doc("metres; 0 unknown");
    s.input<kestrel::vision::StereoCamera>("camera").doc("principal point and focal length");
    s.input<kestrel::Depth>("truth").optional().doc("true depth of the same view, to score");
    s.output<kestrel::vision::DepthObjects>("objects").doc("nearest first");
    s.param<double>("min_depth_m", 0.3, "nearer pixels are ignored").range(0, 1000);
    s.param<double>("max_depth_m", 12.0, "farther pixels are ignored").range(0.01, 1000);
    s.param<double>("step_tolerance", 0.03, "largest relative depth step within a surface")
        .range(0.001, 1);
    s.param<int>("min_pixels", 200, "smallest object, pixels").range(1, 10000000);
    s.param<double>("camera_height_m", 0.0, "level camera's height; 0: no floor removal")
        .range(0, 100);
    s.param<double>("ground_margin_m", 0.15, "pixels this close above the floor are floor")
        .range(0, 10);
    s.param<double>("bin_width", 0.01, "histogram bin width, relative to depth").range(1e-4, 1);
    s.param<int>("max_objects", 32, "the nearest this many are kept").range(1, 1000);
    s.param<std::vector<double>>("truth_range_m", {1.0, 10.0},
                                 "true depths scored, [near, far]")
        .range(0, 1000);
    s.rule("min_depth_m < max_depth_m");
  }

  void configure(const kestrel::Params& p) override {
    min_ = p.get<double>("min_depth_m");
    max_ = p.get<double>("max_depth_m");
    tolerance_ = std::log1p(p.get<double>("step_tolerance"));
    min_pixels_ = p.get<int>("min_pixels");
    height_ = p.get<double>("camera_height_m");
    margin_ = p.get<double>("ground_margin_m");
    bin_ = std::log1p(p.get<double>("bin_width"));
    max_objects_ = p.get<int>("max_objects");
    auto range = p.get<std::vector<double>>("truth_range_m");
    if (range.size() != 2 || range[0] >= range[1]) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           "truth_range_m takes [near, far] with near < far");
    }
    truth_range_ = {range[0], range[1]};
  }

  void process(kestrel::Context& ctx) override {
    auto depth = ctx.input<kestrel::Depth>("depth");
    auto camera = ctx.input<kestrel::vision::StereoCamera>("camera");
    auto truth = ctx.input<kestrel::Depth>("truth");
    const cv::Mat& z = depth->metres;
    kestrel::vision::require_metres(z, "depth", ctx.header().seq);
    kestrel::vision::require_geometry(*camera, ctx.header().seq, false);
    if (truth) kestrel::vision::require_metres(truth->metres, "truth", ctx.header().seq);
    if (truth && truth->metres.size() != z.size()) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           "frame " + std::to_string(ctx.header().seq) +
                               ": truth is not the depth map's size");
    }
    prepare(z, *camera);
    depth_ = &z;
    auto out = ctx.reuse<kestrel::vision::DepthObjects>("objects");
    out->items.clear();
    out->frame_size = z.size();
    // Seeds in raster order; a filled region is closed (255) before the next seed.
    for (int y = 0; y < z.rows; ++y) {
      const std::uint8_t* m = mask_.ptr<std::uint8_t>(y + 1) + 1;
      for (int x = 0; x < z.cols; ++x) {
        if (m[x]) continue;
        cv::Rect box;
        int area = cv::floodFill(log_depth_, mask_, {x, y}, 0, &box, tolerance_, tolerance_,
                                 4 | cv::FLOODFILL_MASK_ONLY | (1 << 8));
        cv::Mat region = mask_(box + cv::Point(1, 1));
        cv::compare(region, 1, region_, cv::CMP_EQ);
        if (area >= min_pixels_) add(*out, z, truth.get(), *camera, box);
        region.setTo(255, region_);
      }
    }
    std::sort(out->items.begin(), out->items.end(),
              [](const DepthObject& a, const DepthObject& b) { return a.depth_m < b.depth_m; });
    if (int(out->items.size()) > max_objects_) out->items.resize(std::size_t(max_objects_));
    ctx.metric("objects", std::int64_t(out->items.size()));
    if (truth) publish_errors(ctx, out->items);
    ctx.emit("objects", std::move(out));
  }

 private:
  // Log depth of the pixels that can belong to objects, and the flood fill's mask: 255 on
  // the one-pixel border and wherever depth is unknown, out of range or floor.
  void prepare(const cv::Mat& z, const kestrel::vision::StereoCamera& camera) {
    mask_.create(z.rows + 2, z.cols + 2, CV_8U);
    mask_.setTo(255);
    log_depth_.create(z.size(), CV_32F);
    const double f = camera.focal_px, cy = camera.principal.y;
    for (int y = 0; y < z.rows; ++y) {
      const float* d = z.ptr<float>(y);
      float* l = log_depth_.ptr<float>(y);
      std::uint8_t* m = mask_.ptr<std::uint8_t>(y + 1) + 1;
      // Height above the floor of a point at depth d on this row: h - (y - cy) d / f.
      const double drop = (y - cy) / f;
      for (int x = 0; x < z.cols; ++x) {
        const float v = d[x];
        bool keep = v > 0 && v >= min_ && v <= max_;
        if (keep && height_ > 0) keep = height_ - drop * v > margin_;
        l[x] = keep ? std::log(v) : 0.0f;
        m[x] = keep ? 0 : 255;
      }
    }
  }

  // The region in `box` (region_ marks it) as an object.
  void add(kestrel::vision::DepthObjects& out, const cv::Mat& z, const kestrel::Depth* truth,
           const kestrel::vision::StereoCamera& camera, cv::Rect box) {
    cv::findContours(region_, contours_, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE, box.tl());
    if (contours_.empty()) return;
    auto outer = std::max_element(contours_.begin(), contours_.end(), [](auto& a, auto& b) {
      return a.size() < b.size();
    });
    // The known depths inside the contour, holes and whatever shows through them included.
    inside_.create(box.size(), CV_8U);
    inside_.setTo(0);
    cv::drawContours(inside_, contours_, int(outer - contours_.begin()), 255, cv::FILLED,
                     cv::LINE_8, cv::noArray(), 0, -box.tl());
    values_.clear();
    for (int y = 0; y < box.height; ++y) {
      const float* d = z.ptr<float>(box.y + y) + box.x;
      const std::uint8_t* in = inside_.ptr<std::uint8_t>(y);
      for (int x = 0; x < box.width; ++x) {
        if (in[x] && d[x] > 0 && d[x] >= min_ && d[x] <= max_) values_.push_back(std::log(d[x]));
      }
    }
    if (values_.empty()) return;
    DepthObject o;
    o.contour = *outer;
    o.box = box;
    o.pixels = int(values_.size());
    o.depth_m = mode(values_);
    const double u = box.x + (box.width - 1) / 2.0;
    o.x_m = (u - camera.principal.x) * o.depth_m / camera.focal_px;
    // The truth by the same estimator over the same pixels: the error is the stereo's, not
    // a difference between two ways of naming an extended object's depth.
    if (truth) o.true_depth_m = true_depth(truth->metres, box);
    out.items.push_back(std::move(o));
  }

  // exp of the mean of the log depths in the fullest bin and its two neighbours.
  double mode(const std::vector<float>& logs) {
    auto [lo, hi] = std::minmax_element(logs.begin(), logs.end());
    const int bins = std::max(1, int((*hi - *lo) / bin_) + 1);
    histogram_.assign(std::size_t(bins), 0);
    for (float v : logs) ++histogram_[std::size_t((v - *lo) / bin_)];
    const int best = int(std::max_element(histogram_.begin(), histogram_.end()) -
                         histogram_.begin());
    const double from = *lo + (best - 1) * bin_, to = *lo + (best + 2) * bin_;
    double sum = 0;
    int n = 0;
    for (float v : logs) {
      if (v >= from && v < to) {
        sum += v;
        ++n;
      }
    }
    return std::exp(sum / n);
  }

  // The truth's mode over the pixels whose depth was known inside the contour.
  double true_depth(const cv::Mat& truth, cv::Rect box) {
    truths_.clear();
    for (int y = 0; y < box.height; ++y) {
      const float* t = truth.ptr<float>(box.y + y) + box.x;
      const float* d = depth_->ptr<float>(box.y + y) + box.x;
      const std::uint8_t* in = inside_.ptr<std::uint8_t>(y);
      for (int x = 0; x < box.width; ++x) {
        if (in[x] && d[x] > 0 && d[x] >= min_ && d[x] <= max_ && t[x] > 0) {
          truths_.push_back(std::log(t[x]));
        }
      }
    }
    return truths_.empty() ? 0.0 : mode(truths_);
  }

  // Scores the frame's objects whose true depth is in range.
  void publish_errors(kestrel::Context& ctx, const std::vector<DepthObject>& items) {
    for (const DepthObject& o : items) {
      const double t = o.true_depth_m;
      if (!(t > 0) || t < truth_range_.first || t > truth_range_.second) continue;
      const double e = std::abs(o.depth_m - t) / t;
      ++errors_[std::min(errors_.size() - 1, std::size_t(e / kErrorBin))];
      ++scored_;
    }
    ctx.metric("scored", scored_);
    ctx.metric("depth_rel_error_median", quantile(0.5));
    ctx.metric("depth_rel_error_p90", quantile(0.9));
  }

  double quantile(double q) const {
    if (!scored_) return 0.0;
    std::int64_t rank = std::int64_t(std::ceil(q * double(scored_))), seen = 0;
    for (std::size_t b = 0; b < errors_.size(); ++b) {
      seen += errors_[b];
      if (seen >= rank) return double(b + 1) * kErrorBin;
    }
    return 1.0;
  }

  static constexpr double kErrorBin = 0.0005;  // 0.05 % bins, up to 100 %
  double min_ = 0.3, max_ = 12, tolerance_ = 0.03, height_ = 0, margin_ = 0.15, bin_ = 0.01;
  int min_pixels_ = 200, max_objects_ = 32;
  std::pair<double, double> truth_range_{1, 10};
  // Work buffers, kept from frame to frame (a node's calls never overlap).
  cv::Mat mask_, log_depth_, region_, inside_;
  const cv::Mat* depth_ = nullptr;  // this call's depth map
  std::vector<std::vector<cv::Point>> contours_;
  std::vector<float> values_, truths_;
  std::vector<int> histogram_;
  std::vector<std::int64_t> errors_ = std::vector<std::int64_t>(2000);
  std::int64_t scored_ = 0;
};

}  // namespace

KESTREL_NODE(ObjectDepth, "object_depth");
