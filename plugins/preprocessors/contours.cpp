#include <kestrel/plugin.hpp>
#include <kestrel/vision/ccd.hpp>
#include <kestrel/vision/gray.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgproc.hpp>

namespace {

namespace kv = kestrel::vision;

// Thesis §2.3, Table 2.5 step 4 (draw contours) as a node of its own: the borders of a
// mask's regions as a vision.contours packet, optionally filled again into a mask.
class Contours final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Borders of the 8-connected regions of a mask (any non-zero pixel is foreground;\n"
        "colour frames are converted to gray first), by Suzuki and Abe's border following\n"
        "(cv::findContours), every border pixel kept. mode external: the outer border of each\n"
        "region; all: the hole borders too (hole: true, parent: the index of the region's\n"
        "outer border in the list). Contours whose area (the polygon through the border\n"
        "pixels' centres: a filled w x h rectangle has (w-1)(h-1)) is below min_area are\n"
        "left out, and with them the holes of a region left out. mask: the kept regions\n"
        "filled, minus their kept holes; made only when wired.\n"
        "  {\"id\": \"blobs\", \"type\": \"contours\", \"inputs\": {\"mask\": \"bin.mask\"},\n"
        "   \"params\": {\"mode\": \"external\", \"min_area\": 20}}");
    s.input<kestrel::Image>("mask")
        .encodings({"mono8", "bgr8", "rgb8"})
        .doc("non-zero = foreground (bgr8, rgb8 converted to gray first)");
    s.output<kv::Contours>("contours").doc("vision.contours, in border-following order");
    s.output<kestrel::Image>("mask").follows("mask").encodings({"mono8"}).doc(
        "0 / 255: the kept contours filled");
    s.param("mode", "external", "which borders").choices({"external", "all"});
    s.param<double>("min_area", 0.0, "smallest contour area kept, in pixels").range(0, 1e9);
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override {
    all_ = p.get<std::string>("mode") == "all";
    min_area_ = p.get<double>("min_area");
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("mask");
    const cv::Mat& gray = kv::gray_of(*in, ctx.scratch<cv::Mat>(), "contours");
    auto out = ctx.reuse<kv::Contours>("contours");  // its vectors keep their capacity
    out->frame_size = gray.size();
    std::size_t n = 0;
    if (!all_) {
      // The allocation-free tracer behind ccd: the same contours cv::findContours gives.
      auto& work = ctx.scratch<kv::BlobWork>();
      kv::external_contours(gray, work);
      for (auto [begin, end] : work.contours) {
        const cv::Mat pts(end - begin, 1, CV_32SC2, work.points.data() + begin);
        const double area = cv::contourArea(pts);
        if (area < min_area_) continue;
        kv::Contour& c = slot(*out, n++);
        c.points.assign(work.points.begin() + begin, work.points.begin() + end);
        c.area = area;
        c.box = cv::boundingRect(pts);
        c.parent = -1;
        c.hole = false;
      }
    } else {
      auto& found = ctx.scratch<std::vector<std::vector<cv::Point>>>();
      auto& tree = ctx.scratch<std::vector<cv::Vec4i>>();
      auto& index = ctx.scratch<std::vector<int>>();  // found -> out, -1 when left out
      cv::findContours(gray, found, tree, cv::RETR_CCOMP, cv::CHAIN_APPROX_NONE);
      index.assign(found.size(), -1);
      // Outer borders first, so that a hole knows whether its region was kept whichever
      // comes first in the list; the list order is kept among those kept.
      for (int pass = 0; pass < 2; ++pass) {
        for (std::size_t i = 0; i < found.size(); ++i) {
          const int parent = tree[i][3];
          if ((parent >= 0) != (pass == 1)) continue;
          if (parent >= 0 && index[parent] < 0) continue;
          if (cv::contourArea(found[i]) >= min_area_) index[i] = 0;
        }
      }
      for (std::size_t i = 0; i < found.size(); ++i) {
        if (index[i] < 0) continue;
        index[i] = static_cast<int>(n);
        kv::Contour& c = slot(*out, n++);
        c.points.assign(found[i].begin(), found[i].end());
        c.area = cv::contourArea(found[i]);
        c.box = cv::boundingRect(found[i]);
        c.hole = tree[i][3] >= 0;
      }
      for (std::size_t i = 0; i < found.size(); ++i) {
        if (index[i] >= 0) out->items[index[i]].parent = tree[i][3] >= 0 ? index[tree[i][3]] : -1;
      }
    }
    out->items.resize(n);
    if (ctx.connected("mask")) emit_mask(ctx, *out);
    ctx.emit("contours", std::move(out));
  }

 private:
  // The n-th item of a pooled list, grown when needed (resize keeps the items' capacity).
  static kv::Contour& slot(kv::Contours& list, std::size_t n) {
    if (list.items.size() <= n) list.items.resize(n + 1);
    return list.items[n];
  }
  // Each region with its holes in one fill, so that the holes stay empty whatever lies
  // inside them.
  static void emit_mask(kestrel::Context& ctx, const kv::Contours& list) {
    auto mask = ctx.reuse<kestrel::Image>("mask");
    mask->mat.create(list.frame_size, CV_8UC1);
    mask->mat = 0;
    const int n = static_cast<int>(list.items.size());
    auto& next = ctx.scratch<std::vector<int>>(1);  // outer -> its first hole -> next hole
    next.assign(n, -1);
    for (int i = n - 1; i >= 0; --i) {
      const kv::Contour& c = list.items[i];
      if (!c.hole) continue;
      next[i] = next[c.parent];  // i goes in front of its region's list
      next[c.parent] = i;
    }
    auto& polys = ctx.scratch<std::vector<const cv::Point*>>();
    auto& sizes = ctx.scratch<std::vector<int>>(2);
    for (int i = 0; i < n; ++i) {
      if (list.items[i].hole) continue;
      polys.clear();
      sizes.clear();
      for (int j = i; j >= 0; j = next[j]) {
        polys.push_back(list.items[j].points.data());
        sizes.push_back(static_cast<int>(list.items[j].points.size()));
      }
      cv::fillPoly(mask->mat, polys.data(), sizes.data(), static_cast<int>(polys.size()),
                   cv::Scalar(255));
    }
    mask->encoding = "mono8";
    ctx.emit("mask", std::move(mask));
  }

  bool all_ = false;
  double min_area_ = 0;
};

}  // namespace

KESTREL_NODE(Contours, "contours");
