#include <atomic>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// Thesis §2.4 / Fig 2.23: each proposed region becomes the CNN's 28x28 input.
class CropResize final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Cuts each region of a frame and resizes it to size (Table 2.6's 28x28 by default):\n"
        "one Patches packet per frame, in the regions' order, each patch a block of its own\n"
        "(crop cuts views at the regions' own sizes). A region partly outside the frame is\n"
        "clipped to it; one with nothing inside is skipped and counted (metric skipped), so\n"
        "the patches' rois are the clipped regions actually cut. Resampling: area (averages\n"
        "the pixels a target pixel covers: no aliasing when shrinking) or linear.\n"
        "Metrics: patches (mean per frame), skipped (total).\n"
        "  {\"id\": \"patches\", \"type\": \"crop_resize\",\n"
        "   \"inputs\": {\"image\": \"gray.image\", \"rois\": \"round.rois\"},\n"
        "   \"params\": {\"size\": [28, 28]}}");
    s.input<kestrel::Image>("image").doc("any encoding");
    s.input<kestrel::Rois>("rois").doc("the regions to cut");
    s.output<kestrel::vision::Patches>("patches")
        .follows("image")
        .size_from([](const kestrel::Params& p) {
          const auto v = p.get<std::vector<double>>("size");
          return v.size() == 2 ? std::pair{int(v[0]), int(v[1])} : std::pair{0, 0};
        })
        .doc("one size-by-size patch per region inside the frame, in the image's encoding");
    s.param<std::vector<double>>("size", {28, 28}, "[width, height] of every patch")
        .range(1, 4096);
    s.param("interpolation", "area", "resampling").choices({"area", "linear"});
    s.rule("size is [width, height], whole numbers", {"size"}, [](const kestrel::Params& p) {
      const auto v = p.get<std::vector<double>>("size");
      return v.size() == 2 && v[0] == std::floor(v[0]) && v[1] == std::floor(v[1]);
    });
    s.reentrant();
  }

  void configure(const kestrel::Params& p) override {
    const auto v = p.get<std::vector<double>>("size");
    size_ = cv::Size(int(v[0]), int(v[1]));
    interpolation_ = p.get<std::string>("interpolation") == "area" ? cv::INTER_AREA
                                                                     : cv::INTER_LINEAR;
  }

  void process(kestrel::Context& ctx) override {
    auto image = ctx.input<kestrel::Image>("image");
    auto rois = ctx.input<kestrel::Rois>("rois");
    const cv::Rect frame(cv::Point(), image->mat.size());
    // A pooled Patches: its patches keep their blocks (Recycle dropped any a reader shares).
    auto out = ctx.reuse<kestrel::vision::Patches>("patches");
    out->frame_size = frame.size();
    out->encoding = image->encoding;
    out->source = nullptr;  // the patches are copies
    std::size_t n = 0;
    std::int64_t skipped = 0;
    for (const cv::Rect& box : rois->boxes) {
      const cv::Rect clipped = box & frame;
      if (clipped.empty()) {
        ++skipped;
        continue;
      }
      if (out->images.size() <= n) {
        out->images.resize(n + 1);
        out->rois.resize(n + 1);
      }
      cv::Mat& patch = out->images[n];
      if (patch.isSubmatrix()) patch.release();  // a block of its own, never a view
      cv::resize(image->mat(clipped), patch, size_, 0, 0, interpolation_);
      out->rois[n] = clipped;
      ++n;
    }
    out->images.resize(n);
    out->rois.resize(n);
    const std::int64_t frames = ++frames_;
    const std::int64_t patches = patches_ += std::int64_t(n);
    const std::int64_t all_skipped = skipped_ += skipped;
    ctx.metric("patches", double(patches) / double(frames));
    ctx.metric("skipped", all_skipped);
    ctx.emit("patches", std::move(out));
  }

 private:
  cv::Size size_{28, 28};
  int interpolation_ = cv::INTER_AREA;
  std::atomic<std::int64_t> frames_{0}, patches_{0}, skipped_{0};
};

}  // namespace

KESTREL_NODE(CropResize, "crop_resize");
