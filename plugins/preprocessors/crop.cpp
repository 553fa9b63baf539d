#include <kestrel/plugin.hpp>
#include <kestrel/vision/types.hpp>

namespace {

// Cuts a frame's regions into patches, as views into the frame: no pixel is copied.
class Crop final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Cuts one patch per region of interest (clipped to the frame; a region wholly outside\n"
        "is an error), in the regions' order; with `rois` unwired the whole image is the one\n"
        "patch, so data-set images and grid-check windows flow through the same nodes.\n"
        "  {\"id\": \"windows\", \"type\": \"crop\",\n"
        "   \"inputs\": {\"image\": \"slice.mask\", \"rois\": \"grid.rois\"}}");
    s.input<kestrel::Image>("image");
    s.input<kestrel::Rois>("rois").optional().doc("regions; unwired: the whole image");
    s.output<kestrel::vision::Patches>("patches").doc("one patch per region");
    s.param<bool>("copy", false, "copy the pixels instead of sharing the frame's");
  }
  void configure(const kestrel::Params& p) override { copy_ = p.get<bool>("copy"); }
  void process(kestrel::Context& ctx) override {
    auto image = ctx.input<kestrel::Image>("image");
    auto rois = ctx.input<kestrel::Rois>("rois");
    const cv::Rect frame(cv::Point(0, 0), image->mat.size());
    kestrel::vision::Patches out;
    out.frame_size = frame.size();
    out.encoding = image->encoding;
    auto add = [&](const cv::Rect& r) {
      cv::Rect clipped = r & frame;
      if (clipped.empty()) {
        throw kestrel::Error(kestrel::ErrorCode::kNode,
                             "region " + std::to_string(out.rois.size()) + " lies outside the " +
                                 std::to_string(frame.width) + "x" + std::to_string(frame.height) +
                                 " frame");
      }
      cv::Mat view = image->mat(clipped);
      out.images.push_back(copy_ ? view.clone() : view);
      out.rois.push_back(clipped);
    };
    if (rois) {
      out.images.reserve(rois->boxes.size());
      for (const auto& r : rois->boxes) add(r);
    } else {
      add(frame);
    }
    ctx.emit("patches", std::move(out));
  }

 private:
  bool copy_ = false;
};

}  // namespace

KESTREL_NODE(Crop, "crop");
