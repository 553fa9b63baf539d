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
    s.input<kestrel::Image>("image").doc("any encoding");
    s.input<kestrel::Rois>("rois").optional().doc("regions; unwired: the whole image");
    s.output<kestrel::vision::Patches>("patches").follows("image").resized().doc(
        "one patch per region, in the image's encoding");
    s.param<bool>("copy", false, "copy the pixels instead of sharing the frame's");
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override { copy_ = p.get<bool>("copy"); }
  void process(kestrel::Context& ctx) override {
    auto image = ctx.input<kestrel::Image>("image");
    auto rois = ctx.input<kestrel::Rois>("rois");
    const cv::Rect frame(cv::Point(0, 0), image->mat.size());
    // A pooled Patches: its vectors keep their capacity and, with `copy`, its patches their
    // blocks (Recycle dropped any a reader still shares).
    auto out = ctx.reuse<kestrel::vision::Patches>("patches");
    out->frame_size = frame.size();
    out->encoding = image->encoding;
    out->source = copy_ ? nullptr : image;
    const std::size_t n = rois ? rois->boxes.size() : 1;
    out->images.resize(n);
    out->rois.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      cv::Rect clipped = (rois ? rois->boxes[i] : frame) & frame;
      if (clipped.empty()) {
        throw kestrel::Error(kestrel::ErrorCode::kNode,
                             "region " + std::to_string(i) + " lies outside the " +
                                 std::to_string(frame.width) + "x" + std::to_string(frame.height) +
                                 " frame");
      }
      cv::Mat view = image->mat(clipped);
      cv::Mat& patch = out->images[i];
      if (!copy_) {
        patch = view;
      } else {
        if (patch.isSubmatrix()) patch.release();  // copy into a block of its own, never a view
        view.copyTo(patch);
      }
      out->rois[i] = clipped;
    }
    ctx.emit("patches", std::move(out));
  }

 private:
  bool copy_ = false;
};

}  // namespace

KESTREL_NODE(Crop, "crop");
