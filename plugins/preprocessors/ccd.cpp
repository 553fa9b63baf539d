#include <kestrel/plugin.hpp>
#include <kestrel/vision/ccd.hpp>
#include <kestrel/vision/types.hpp>

namespace {

using kestrel::vision::CcdNorm;

// AR.Drone paper, Section 2 and Figure 3: centroid-contour distance, the distance from a fixed
// point (the paper's 35x35 of a 70x70 window) to the contour at every degree: 360 features.
class Ccd final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Centroid-contour distance of each patch (a binary mask): the contour of its largest\n"
        "blob, and for each of `bins` directions (bin k at k*360/bins degrees, counter-\n"
        "clockwise from +x) the distance from `fixed_point` to the farthest contour point\n"
        "that way. Defined results: a direction the contour never crosses gives 0, and an\n"
        "empty patch gives all zeros (and no shape box). normalize: none (pixels), max\n"
        "(divided by the largest distance), window (divided by the distance from the fixed\n"
        "point to the farthest patch corner, so values are in [0, 1] and size is kept).\n"
        "origin centroid: distances from the main blob's centroid instead of the fixed point\n"
        "(the blob is still the one holding the fixed point): features that do not move with\n"
        "the object inside the window; align max: bins rotated so the farthest direction is\n"
        "bin 0, features that do not turn with the object.\n"
        "  {\"id\": \"ccd\", \"type\": \"ccd\", \"inputs\": {\"patches\": \"windows.patches\"},\n"
        "   \"params\": {\"bins\": 360, \"fixed_point\": [35, 35]}}");
    s.input<kestrel::vision::Patches>("patches").encodings({"mono8"}).doc("masks (0 / 255)");
    s.output<kestrel::vision::FeatureSet>("features")
        .length_from([](const kestrel::Params& p) { return p.get<int>("bins"); })
        .doc("bins values per patch");
    s.param<int>("bins", 360, "directions, evenly spaced").range(4, 3600);
    s.param<std::vector<double>>("fixed_point", {35.0, 35.0},
                                 "[x, y] in patch pixels; [] for the patch centre")
        .range(0, 4096);
    s.param("normalize", "none", "distance scaling").choices({"none", "max", "window"});
    s.param("origin", "fixed_point", "where distances are measured from")
        .choices({"fixed_point", "centroid"});
    s.param("align", "none", "rotate the bins so the farthest direction is first")
        .choices({"none", "max"});
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override {
    bins_ = p.get<int>("bins");
    auto f = p.get<std::vector<double>>("fixed_point");
    if (!f.empty() && f.size() != 2) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, "fixed_point takes [x, y] or [], not " +
                                                           std::to_string(f.size()) + " values");
    }
    centre_ = f.empty();
    if (!centre_) fixed_ = cv::Point2f(float(f[0]), float(f[1]));
    auto n = p.get<std::string>("normalize");
    norm_ = n == "max" ? CcdNorm::kMax : n == "window" ? CcdNorm::kWindow : CcdNorm::kNone;
    centroid_ = p.get<std::string>("origin") == "centroid";
    align_ = p.get<std::string>("align") == "max";
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::vision::Patches>("patches");
    // A pooled FeatureSet (its vectors keep their capacity, each item its `bins` values) and
    // this context's contour buffers: a steady stream allocates nothing.
    auto out = ctx.reuse<kestrel::vision::FeatureSet>("features");
    auto& work = ctx.scratch<kestrel::vision::BlobWork>();
    out->frame_size = in->frame_size;
    out->items.resize(in->images.size());
    out->shapes.resize(in->images.size());
    for (std::size_t i = 0; i < in->images.size(); ++i) {
      const cv::Mat& m = in->images[i];
      if (m.type() != CV_8UC1) {
        throw kestrel::Error(
            kestrel::ErrorCode::kNode,
            "ccd takes mono8 masks, patch " + std::to_string(i) + " is " + in->encoding);
      }
      cv::Point2f f = centre_ ? cv::Point2f((m.cols - 1) / 2.0f, (m.rows - 1) / 2.0f) : fixed_;
      if (f.x >= m.cols || f.y >= m.rows) {
        throw kestrel::Error(kestrel::ErrorCode::kNode,
                             "fixed_point (" + std::to_string(f.x) + ", " + std::to_string(f.y) +
                                 ") lies outside patch " + std::to_string(i) + " (" +
                                 std::to_string(m.cols) + "x" + std::to_string(m.rows) + ")");
      }
      auto& item = out->items[i];
      item.values.resize(bins_);
      item.roi = in->rois[i];
      item.label = -1;
      const kestrel::vision::Blob* blob =
          kestrel::vision::ccd(m, f, bins_, norm_, item.values.data(), work, centroid_, align_);
      out->shapes[i] =
          blob ? cv::Rect2f(float(blob->box.x + item.roi.x), float(blob->box.y + item.roi.y),
                            float(blob->box.width), float(blob->box.height))
               : cv::Rect2f();
    }
    ctx.emit("features", std::move(out));
  }

 private:
  int bins_ = 360;
  bool centre_ = false, centroid_ = false, align_ = false;
  cv::Point2f fixed_{35, 35};
  CcdNorm norm_ = CcdNorm::kNone;
};

}  // namespace

KESTREL_NODE(Ccd, "ccd");
