#include <algorithm>
#include <atomic>
#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/geometry.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// Thesis §2.4: circular targets' regions of interest proposed by the Hough circle transform.
class HoughCircles final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Finds circles by OpenCV's Hough transform (cv::HoughCircles) and proposes each as a\n"
        "region: the square of side 2 r margin around it (not clipped: crop_resize clips).\n"
        "gradient: Canny edges (high threshold canny_high, low half of it), votes for centres\n"
        "along the gradient at accumulator resolution 1/dp, a centre kept with at least\n"
        "votes votes; gradient_alt: the same edges, a circle kept when its perfectness (0-1)\n"
        "is at least perfectness. Circles are at least min_dist_px apart, of radius\n"
        "radius_px [min, max]; at most max_circles, most votes first. A tilted circle (an\n"
        "ellipse) is found while its axes differ by less than about a third. Metrics:\n"
        "circles (mean per frame).\n"
        "  {\"id\": \"hough\", \"type\": \"hough_circles\", \"inputs\": {\"image\": \"gray.image\"},\n"
        "   \"params\": {\"radius_px\": [12, 48], \"votes\": 28}}");
    s.input<kestrel::Image>("image").encodings({"mono8"}).doc("a gray frame (blurred helps)");
    s.output<kestrel::Rois>("rois").doc("one square box per circle, most votes first");
    s.output<kestrel::Detections>("circles").doc(
        "the same boxes with score = the accumulator's votes (gradient) or the count of edge "
        "points supporting the circle (gradient_alt)");
    s.param("method", "gradient", "cv::HOUGH_GRADIENT or cv::HOUGH_GRADIENT_ALT")
        .choices({"gradient", "gradient_alt"});
    s.param<double>("dp", 1.5, "image / accumulator resolution").range(1, 4);
    s.param<double>("min_dist_px", 20, "least distance between centres").range(1, 4096);
    s.param<double>("canny_high", 100, "Canny's high threshold (low = half)").range(1, 1000);
    s.param<double>("votes", 28, "gradient: least accumulator votes for a centre").range(1, 1000);
    // OpenCV takes gradient_alt's param2 below 1 (later versions refuse 1; 4.6 finds nothing).
    s.param<double>("perfectness", 0.8, "gradient_alt: least circle perfectness")
        .range(0.01, 0.99);
    s.param<std::vector<double>>("radius_px", {12, 48}, "[min, max] radius, pixels")
        .range(1, 4096);
    s.param<int>("max_circles", 64, "most circles per frame").range(1, 10000);
    s.param<double>("margin", 1.0, "box side / circle diameter").range(0.1, 4);
    s.rule("radius_px is [min, max] with min <= max", {"radius_px"}, [](const kestrel::Params& p) {
      auto r = p.get<std::vector<double>>("radius_px");
      return r.size() == 2 && r[0] <= r[1];
    });
    s.reentrant();
  }

  void configure(const kestrel::Params& p) override {
    alt_ = p.get<std::string>("method") == "gradient_alt";
    dp_ = p.get<double>("dp");
    min_dist_ = p.get<double>("min_dist_px");
    canny_ = p.get<double>("canny_high");
    threshold_ = alt_ ? p.get<double>("perfectness") : p.get<double>("votes");
    const auto r = p.get<std::vector<double>>("radius_px");
    min_r_ = int(std::floor(r[0]));
    max_r_ = int(std::ceil(r[1]));
    max_circles_ = p.get<int>("max_circles");
    margin_ = p.get<double>("margin");
  }

  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    if (in->mat.type() != CV_8UC1) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           "hough_circles takes mono8 images, not " + in->encoding);
    }
    // (x, y, radius, votes): a local, as the node is reentrant.
    std::vector<cv::Vec4f> found;
    cv::HoughCircles(in->mat, found, alt_ ? cv::HOUGH_GRADIENT_ALT : cv::HOUGH_GRADIENT, dp_,
                     min_dist_, canny_, threshold_, min_r_, max_r_);
    // cv::HoughCircles gives them most votes first; gradient_alt in no stated order.
    std::stable_sort(found.begin(), found.end(),
                     [](const cv::Vec4f& a, const cv::Vec4f& b) { return a[3] > b[3]; });
    if (int(found.size()) > max_circles_) found.resize(std::size_t(max_circles_));
    auto rois = ctx.reuse<kestrel::Rois>("rois");
    auto circles = ctx.reuse<kestrel::Detections>("circles");
    rois->frame_size = circles->frame_size = in->mat.size();
    rois->boxes.clear();
    circles->items.resize(found.size());
    for (std::size_t i = 0; i < found.size(); ++i) {
      const auto& c = found[i];
      const cv::Rect box =
          kestrel::vision::square_around({c[0], c[1]}, 2.0 * double(c[2]) * margin_);
      rois->boxes.push_back(box);
      auto& d = circles->items[i];
      d.label = 0;
      d.name = "circle";
      d.score = c[3];
      d.box = cv::Rect2f(box);
    }
    // Reentrant: two calls may count at once.
    const std::int64_t frames = ++frames_;
    const std::int64_t total = circles_ += std::int64_t(found.size());
    ctx.metric("circles", double(total) / double(frames));
    ctx.emit("rois", std::move(rois));
    ctx.emit("circles", std::move(circles));
  }

 private:
  bool alt_ = false;
  double dp_ = 1.5, min_dist_ = 20, canny_ = 100, threshold_ = 28, margin_ = 1.0;
  int min_r_ = 12, max_r_ = 48, max_circles_ = 64;
  std::atomic<std::int64_t> frames_{0}, circles_{0};
};

}  // namespace

KESTREL_NODE(HoughCircles, "hough_circles");
