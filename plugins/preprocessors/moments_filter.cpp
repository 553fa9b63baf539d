#include <algorithm>
#include <atomic>
#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/geometry.hpp>
#include <kestrel/vision/moments.hpp>
#include <numbers>
#include <opencv2/imgproc.hpp>

namespace {

// The scaled invariants of a reference shape, measured on a drawing of it as the candidates
// are measured (pixels, not the continuous shape), so the sampling bias cancels.
cv::Vec3d reference_invariants(const std::string& shape) {
  constexpr int kSide = 256, kR = 100;
  cv::Mat m = cv::Mat::zeros(kSide, kSide, CV_8U);
  const cv::Point c(kSide / 2, kSide / 2);
  if (shape == "ellipse") {
    cv::circle(m, c, kR, 255, -1, cv::LINE_8);
  } else if (shape == "square") {
    cv::rectangle(m, c - cv::Point(kR, kR), c + cv::Point(kR, kR), 255, -1, cv::LINE_8);
  } else {  // triangle
    const double h = kR * std::sqrt(3.0) / 2;
    const cv::Point pts[3] = {c + cv::Point(0, -kR), c + cv::Point(int(h), kR / 2),
                              c + cv::Point(-int(h), kR / 2)};
    cv::fillConvexPoly(m, pts, 3, 255, cv::LINE_8);
  }
  return kestrel::vision::scaled_invariants(
      kestrel::vision::affine_invariants(cv::moments(m, true)));
}

// Thesis §2.4: region proposals kept by the affine moment invariants of their blob, so that
// what the CNN sees is round (from any viewing angle) and what is plainly not never reaches it.
class MomentsFilter final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Keeps the regions whose main blob has the affine moment invariants of a reference\n"
        "shape (Flusser & Suk's I1, I2, I3: unchanged by rotation, scale, shear and tilt, so\n"
        "a circle seen at an angle measures as a circle). Per region: a window of `context`\n"
        "times its size around its centre, clipped to the frame, is split by Otsu's\n"
        "threshold; the side that covers less of the window's border is the object; while\n"
        "the object covers more than 5% of the border the window grows 1.6 times (twice at\n"
        "most: the circle found may be a target's inner ring); its holes are filled (a ring\n"
        "or a bull's-eye measures as its outline, a disc); the connected blob nearest the\n"
        "centre is measured. With refine, a kept region becomes the square of side margin\n"
        "times the blob box's longer side, on the box's centre. Its invariants scaled by the\n"
        "ellipse's I1 (an ellipse is (1, 0, 0), a square (1.097, 0, 0)) must lie within\n"
        "max_distance (Euclidean) of one of `reference` (ellipse, square, triangle), and it\n"
        "must cover at least min_fill of the region. A kept region whose box overlaps one\n"
        "kept before it by merge_iou (IoU) is merged into that one (two circles found on\n"
        "one target). Regions keep their order. Metrics: regions, kept, merged (totals),\n"
        "kept_share.\n"
        "  {\"id\": \"round\", \"type\": \"moments_filter\",\n"
        "   \"inputs\": {\"image\": \"gray.image\", \"rois\": \"hough.rois\"},\n"
        "   \"params\": {\"reference\": [\"ellipse\"], \"max_distance\": 0.05}}");
    s.input<kestrel::Image>("image").encodings({"mono8"}).doc("the frame the regions are in");
    s.input<kestrel::Rois>("rois").doc("candidate regions");
    s.output<kestrel::Rois>("rois").doc("the regions kept, in their order");
    s.output<kestrel::Detections>("candidates")
        .doc("every region, score = its distance, label 0 kept / 1 not (name rejected or merged)");
    s.param("reference", nlohmann::json::array({"ellipse"}),
            "shapes to keep: any of ellipse, square, triangle");
    s.param<double>("max_distance", 0.05, "largest distance to a reference").range(0, 100);
    s.param<double>("context", 2.0, "window side / region side, first try").range(1, 8);
    s.param<double>("min_fill", 0.2, "least blob area / region area").range(0, 1);
    s.param<bool>("refine", true, "a kept region becomes the square around its blob");
    s.param<double>("margin", 1.0, "refine: square side / the blob box's longer side")
        .range(0.5, 4);
    s.param<double>("merge_iou", 0.5, "a kept region overlapping an earlier one this much is "
                    "merged into it (intersection over union; 1: only the same box)")
        .range(0.01, 1);
    s.reentrant();
  }

  void configure(const kestrel::Params& p) override {
    const nlohmann::json& ref = p.at("reference");
    auto bad = [&](const std::string& why) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           "reference " + why + ": a list of ellipse, square, triangle");
    };
    if (!ref.is_array() || ref.empty()) bad("must not be empty");
    references_.clear();
    for (const auto& r : ref) {
      if (!r.is_string()) bad("holds " + r.dump());
      const auto name = r.get<std::string>();
      if (name != "ellipse" && name != "square" && name != "triangle") bad("holds '" + name + "'");
      references_.push_back(reference_invariants(name));
    }
    max_distance_ = p.get<double>("max_distance");
    context_ = p.get<double>("context");
    min_fill_ = p.get<double>("min_fill");
    refine_ = p.get<bool>("refine");
    margin_ = p.get<double>("margin");
    merge_iou_ = p.get<double>("merge_iou");
  }

  void process(kestrel::Context& ctx) override {
    auto image = ctx.input<kestrel::Image>("image");
    auto in = ctx.input<kestrel::Rois>("rois");
    if (image->mat.type() != CV_8UC1) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           "moments_filter takes mono8 images, not " + image->encoding);
    }
    auto out = ctx.reuse<kestrel::Rois>("rois");
    auto candidates = ctx.reuse<kestrel::Detections>("candidates");
    out->frame_size = candidates->frame_size = image->mat.size();
    out->boxes.clear();
    candidates->items.resize(in->boxes.size());
    auto& w = ctx.scratch<Work>();  // the calling context's: calls may overlap
    std::int64_t merged = 0;
    for (std::size_t i = 0; i < in->boxes.size(); ++i) {
      const cv::Rect& box = in->boxes[i];
      const Blob blob = measure(image->mat, box, w);
      bool keep = blob.distance <= max_distance_;
      const cv::Rect& kept = refine_ && keep ? blob.box : box;
      // Two circles of one target (its inner and outer edge, found a few pixels apart) box
      // the same blob: the first, with more votes, stands for both.
      const bool duplicate =
          keep && std::any_of(out->boxes.begin(), out->boxes.end(), [&](const cv::Rect& b) {
            return kestrel::vision::iou(b, kept) >= merge_iou_;
          });
      keep = keep && !duplicate;
      merged += duplicate;
      if (keep) out->boxes.push_back(kept);
      auto& c = candidates->items[i];
      c.label = keep ? 0 : 1;
      c.name = keep ? "kept" : duplicate ? "merged" : "rejected";
      c.score = float(blob.distance);
      c.box = cv::Rect2f(kept);
    }
    const std::int64_t regions = regions_ += std::int64_t(in->boxes.size());
    const std::int64_t kept = kept_ += std::int64_t(out->boxes.size());
    ctx.metric("regions", regions);
    ctx.metric("kept", kept);
    ctx.metric("kept_share", regions ? double(kept) / double(regions) : 1.0);
    ctx.metric("merged", merged_ += merged);
    ctx.emit("rois", std::move(out));
    ctx.emit("candidates", std::move(candidates));
  }

 private:
  struct Work {
    cv::Mat window, binary, padded, filled, labels, stats, centroids, blob;
  };

  // What a region's blob measures: its distance to the nearest reference (infinity where
  // there is no blob: an empty window, a blob under min_fill) and the square around it.
  struct Blob {
    double distance = INFINITY;
    cv::Rect box;
  };

  Blob measure(const cv::Mat& frame, const cv::Rect& box, Work& w) const {
    const cv::Point2d centre(box.x + box.width / 2.0, box.y + box.height / 2.0);
    const cv::Rect whole(cv::Point(), frame.size());
    // A target's rings share a centre and the circle found may be an inner one: while the
    // object side reaches the window's border, the window grows.
    double scale = context_;
    cv::Rect window;
    for (int attempt = 0; attempt < 3; ++attempt, scale *= 1.6) {
      const cv::Size2d side(box.width * scale, box.height * scale);
      window = cv::Rect(cv::Point(int(std::lround(centre.x - side.width / 2)),
                                  int(std::lround(centre.y - side.height / 2))),
                        cv::Size(int(std::lround(side.width)), int(std::lround(side.height)))) &
               whole;
      if (window.width < 3 || window.height < 3) return {};
      cv::threshold(frame(window), w.binary, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
      // The object is the side that covers less of the window's border.
      const cv::Mat& b = w.binary;
      const int border = 2 * (b.cols + b.rows) - 4;
      int on = cv::countNonZero(b.row(0)) + cv::countNonZero(b.row(b.rows - 1)) +
               cv::countNonZero(b.col(0)) + cv::countNonZero(b.col(b.cols - 1));
      on -= (b.at<std::uint8_t>(0, 0) + b.at<std::uint8_t>(0, b.cols - 1) +
             b.at<std::uint8_t>(b.rows - 1, 0) + b.at<std::uint8_t>(b.rows - 1, b.cols - 1)) /
            255;
      if (2 * on > border) {
        cv::bitwise_not(w.binary, w.binary);
        on = border - on;
      }
      // A few object pixels on the border are ground texture or a neighbour's edge.
      if (on <= border / 20 || window == whole) break;
    }
    // Holes filled: what the ground, flooded from outside the window, does not reach.
    const cv::Mat& b = w.binary;
    cv::copyMakeBorder(b, w.padded, 1, 1, 1, 1, cv::BORDER_CONSTANT, 0);
    cv::floodFill(w.padded, cv::Point(0, 0), 128);
    cv::compare(w.padded(cv::Rect(1, 1, b.cols, b.rows)), 128, w.filled, cv::CMP_NE);
    const int n = cv::connectedComponentsWithStats(w.filled, w.labels, w.stats, w.centroids, 8,
                                                   CV_32S);
    // The blob nearest the region's centre, of those large enough.
    const cv::Point2d c(centre.x - window.x, centre.y - window.y);
    const double least = min_fill_ * box.area();
    int best = -1;
    double best_d = INFINITY;
    for (int l = 1; l < n; ++l) {
      if (w.stats.at<int>(l, cv::CC_STAT_AREA) < least) continue;
      const cv::Point2d at(w.centroids.at<double>(l, 0), w.centroids.at<double>(l, 1));
      const double d = cv::norm(at - c);
      if (d < best_d) best_d = d, best = l;
    }
    if (best < 0) return {};
    cv::compare(w.labels, best, w.blob, cv::CMP_EQ);
    const cv::Vec3d v = kestrel::vision::scaled_invariants(
        kestrel::vision::affine_invariants(cv::moments(w.blob, true)));
    Blob out;
    for (const auto& r : references_) out.distance = std::min(out.distance, cv::norm(v - r));
    // The square around the blob's box, on the box's centre: a tilted target keeps its shape
    // when the square is resized.
    const cv::Rect bb(w.stats.at<int>(best, cv::CC_STAT_LEFT) + window.x,
                      w.stats.at<int>(best, cv::CC_STAT_TOP) + window.y,
                      w.stats.at<int>(best, cv::CC_STAT_WIDTH),
                      w.stats.at<int>(best, cv::CC_STAT_HEIGHT));
    out.box = kestrel::vision::square_around({bb.x + bb.width / 2.0, bb.y + bb.height / 2.0},
                                             std::max(bb.width, bb.height) * margin_);
    return out;
  }

  std::vector<cv::Vec3d> references_;
  double max_distance_ = 0.05, context_ = 2.0, min_fill_ = 0.2, margin_ = 1.0, merge_iou_ = 0.5;
  bool refine_ = true;
  std::atomic<std::int64_t> regions_{0}, kept_{0}, merged_{0};
};

}  // namespace

KESTREL_NODE(MomentsFilter, "moments_filter");
