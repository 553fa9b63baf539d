#include <kestrel/plugin.hpp>
#include <kestrel/vision/stereo.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// Disparity to metres: z = f B / d, the camera's focal length and baseline from the source.
class DepthFromDisparity final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Depth from disparity: z = focal_px x baseline_m / d, metres along the optical axis,\n"
        "with the rectified camera's focal length and baseline (the `camera` input, from\n"
        "`stereo` or `synthetic_stereo`). Unknown disparities, and depths outside\n"
        "[min_depth_m, max_depth_m], are 0 (unknown).\n"
        "  {\"id\": \"depth\", \"type\": \"depth\",\n"
        "   \"inputs\": {\"disparity\": \"disparity.disparity\", \"camera\": \"camera.camera\"}}");
    s.input<kestrel::Image>("disparity").encodings({"f32"}).doc("pixels; 0 unknown");
    s.input<kestrel::vision::StereoCamera>("camera").doc("focal length and baseline");
    s.output<kestrel::Depth>("depth").doc("metres; 0 unknown");
    s.param<double>("min_depth_m", 0.2, "nearer is unknown").range(0, 1000);
    s.param<double>("max_depth_m", 40.0, "farther is unknown").range(0.01, 10000);
    s.rule("min_depth_m < max_depth_m");
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override {
    min_ = p.get<double>("min_depth_m");
    max_ = p.get<double>("max_depth_m");
  }
  void process(kestrel::Context& ctx) override {
    auto disparity = ctx.input<kestrel::Image>("disparity");
    auto camera = ctx.input<kestrel::vision::StereoCamera>("camera");
    kestrel::vision::require_geometry(*camera, ctx.header().seq, true);
    auto out = ctx.reuse<kestrel::Depth>("depth");
    // OpenCV's division by zero gives 0: unknown stays unknown.
    cv::divide(camera->focal_px * camera->baseline_m, disparity->mat, out->metres, CV_32F);
    cv::threshold(out->metres, out->metres, max_, 0, cv::THRESH_TOZERO_INV);
    cv::threshold(out->metres, out->metres, min_, 0, cv::THRESH_TOZERO);
    ctx.emit("depth", std::move(out));
  }

 private:
  double min_ = 0.2, max_ = 40;
};

}  // namespace

KESTREL_NODE(DepthFromDisparity, "depth");
