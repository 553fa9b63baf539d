#include <kestrel/plugin.hpp>
#include <kestrel/vision/device.hpp>
#include <kestrel/vision/gray.hpp>
#include <opencv2/core.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/saliency.hpp>
#include <vector>

namespace {

// Thesis §2.1, Table 2.1: saliency detection with and without the GPU. The thesis ran it
// through OpenCV's CUDA modules; here the accelerated path is OpenCV's transparent API
// (cv::UMat through OpenCL), which any OpenCL device runs, PoCL on a CPU included.
class Saliency final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Static saliency of a frame (colour frames are converted to gray, BT.601).\n"
        "spectral_residual: Hou & Zhang (CVPR 2007), on a 64x64 copy of the frame: the log\n"
        "amplitude spectrum minus its 3x3 mean, back with the phase, squared magnitude\n"
        "after a 5x5 Gaussian (sigma 8), scaled by its maximum and resized to the frame\n"
        "(cv::saliency::StaticSaliencySpectralResidual; device opencl: the same steps on\n"
        "cv::UMat in float, through OpenCV's OpenCL kernels). fine_grained: Montabone &\n"
        "Soto (2010) centre-surround differences at full size\n"
        "(cv::saliency::StaticSaliencyFineGrained; CPU only). mask: Otsu's level of the\n"
        "map (computed on the CPU from the downloaded map on both devices); rois: the\n"
        "bounding boxes of the mask's 8-connected regions of at least min_area pixels.\n"
        "  {\"id\": \"salient\", \"type\": \"saliency\", \"inputs\": {\"image\": "
        "\"camera.image\"},\n"
        "   \"params\": {\"method\": \"spectral_residual\", \"device\": \"opencl\"}}");
    s.input<kestrel::Image>("image").encodings({"mono8", "bgr8", "rgb8"});
    s.output<kestrel::Image>("map").follows("image").encodings({"mono8"}).doc(
        "saliency 0..255 (scaled by its maximum: 255 at the most salient point), the input's size");
    s.output<kestrel::Image>("mask").follows("image").encodings({"mono8"}).doc(
        "255 where the map is above its Otsu level, else 0; the input's size");
    s.output<kestrel::Rois>("rois").doc("boxes of the mask's connected regions (when wired)");
    s.param("method", "spectral_residual", "the saliency model")
        .choices({"spectral_residual", "fine_grained"});
    s.param<int>("min_area", 16, "rois: smallest region kept, in pixels").range(1, 100000000);
    kestrel::vision::DeviceParam::declare(
        s, {"method"},
        [](const kestrel::Params& p) { return p.get<std::string>("method") == "fine_grained"; },
        "method spectral_residual (fine_grained has no OpenCL path)");
  }
  void configure(const kestrel::Params& p) override {
    fine_ = p.get<std::string>("method") == "fine_grained";
    min_area_ = p.get<int>("min_area");
    device_.configure(p, !fine_);
  }
  void start() override {
    device_.start(context());
    if (fine_)
      fine_grained_ = cv::saliency::StaticSaliencyFineGrained::create();
    else
      residual_ = cv::saliency::StaticSaliencySpectralResidual::create();
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    auto map = ctx.reuse<kestrel::Image>("map");  // a frame of the same size keeps its block
    if (device_.opencl()) {
      spectral_residual_opencl(ctx, *in, map->mat);
    } else {
      const cv::Mat& gray = kestrel::vision::gray_of(*in, ctx.scratch<cv::Mat>(0), "saliency");
      cv::Mat& f = ctx.scratch<cv::Mat>(1);
      const bool ok =
          fine_ ? fine_grained_->computeSaliency(gray, f) : residual_->computeSaliency(gray, f);
      if (!ok) throw kestrel::Error(kestrel::ErrorCode::kNode, "saliency: the model failed");
      // spectral_residual gives CV_32F in 0..1 (1 at the maximum); fine_grained CV_8U.
      if (f.depth() == CV_8U)
        f.copyTo(map->mat);
      else
        f.convertTo(map->mat, CV_8U, 255.0);
    }
    map->encoding = "mono8";
    auto mask = ctx.reuse<kestrel::Image>("mask");
    const double level =
        cv::threshold(map->mat, mask->mat, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
    mask->encoding = "mono8";
    ctx.metric("otsu_level", level);
    if (ctx.connected("rois")) {
      auto rois = ctx.reuse<kestrel::Rois>("rois");
      rois->boxes.clear();
      rois->frame_size = mask->mat.size();
      cv::Mat& labels = ctx.scratch<cv::Mat>(2);
      cv::Mat& stats = ctx.scratch<cv::Mat>(3);
      cv::Mat& centroids = ctx.scratch<cv::Mat>(4);
      const int n = cv::connectedComponentsWithStats(mask->mat, labels, stats, centroids, 8);
      for (int i = 1; i < n; ++i) {  // 0 is the background
        if (stats.at<int>(i, cv::CC_STAT_AREA) < min_area_) continue;
        rois->boxes.emplace_back(
            stats.at<int>(i, cv::CC_STAT_LEFT), stats.at<int>(i, cv::CC_STAT_TOP),
            stats.at<int>(i, cv::CC_STAT_WIDTH), stats.at<int>(i, cv::CC_STAT_HEIGHT));
      }
      ctx.emit("rois", std::move(rois));
    }
    ctx.emit("map", std::move(map));
    ctx.emit("mask", std::move(mask));
  }

 private:
  // Hou & Zhang (2007) eq. (5)-(7), step for step as contrib's computeSaliencyImpl, on
  // cv::UMat so that each step is an OpenCL kernel: resize to 64x64 gray, DFT, log
  // amplitude A, residual R = A - h3 * A (h3: 3x3 mean), S = |IDFT(exp(R + i P))| (P: the
  // phase), Gaussian 5x5 sigma 8, squared, divided by its maximum, resized to the frame.
  // In float where contrib uses double (an OpenCL device need not have fp64).
  void spectral_residual_opencl(kestrel::Context& ctx, const kestrel::Image& in, cv::Mat& out) {
    kestrel::vision::check_8bit(in, "saliency");
    kestrel::vision::DeviceParam::use_here();
    auto u = [&](int i) -> cv::UMat& { return ctx.scratch<cv::UMat>(i); };
    in.mat.copyTo(u(0));  // the upload
    const cv::UMat* gray = &u(0);
    if (in.mat.channels() == 3) {
      cv::cvtColor(u(0), u(1), in.encoding == "bgr8" ? cv::COLOR_BGR2GRAY : cv::COLOR_RGB2GRAY);
      gray = &u(1);
    }
    cv::resize(*gray, u(2), {64, 64}, 0, 0, cv::INTER_LINEAR);
    u(2).convertTo(u(3), CV_32F);
    cv::dft(u(3), u(4), cv::DFT_COMPLEX_OUTPUT);  // the real frame's full complex spectrum
    std::vector<cv::UMat>& re_im = ctx.scratch<std::vector<cv::UMat>>();
    cv::split(u(4), re_im);
    cv::cartToPolar(re_im[0], re_im[1], u(5), u(6));  // amplitude, phase
    cv::log(u(5), u(5));
    cv::blur(u(5), u(7), {3, 3}, {-1, -1}, cv::BORDER_DEFAULT);
    cv::subtract(u(5), u(7), u(5));
    cv::exp(u(5), u(5));
    cv::polarToCart(u(5), u(6), re_im[0], re_im[1]);
    cv::merge(re_im, u(4));
    cv::dft(u(4), u(8), cv::DFT_INVERSE | cv::DFT_COMPLEX_OUTPUT);
    cv::split(u(8), re_im);
    cv::magnitude(re_im[0], re_im[1], u(5));
    cv::GaussianBlur(u(5), u(7), {5, 5}, 8, 0, cv::BORDER_DEFAULT);
    cv::multiply(u(7), u(7), u(5));
    double max = 0;
    cv::minMaxLoc(u(5), nullptr, &max);
    cv::resize(u(5), u(9), in.mat.size(), 0, 0, cv::INTER_LINEAR);
    u(9).convertTo(u(10), CV_8U, max > 0 ? 255.0 / max : 0.0);
    u(10).copyTo(out);  // the download
  }

  bool fine_ = false;
  int min_area_ = 16;
  kestrel::vision::DeviceParam device_;
  cv::Ptr<cv::saliency::StaticSaliencySpectralResidual> residual_;  // made in start
  cv::Ptr<cv::saliency::StaticSaliencyFineGrained> fine_grained_;
};

}  // namespace

KESTREL_NODE(Saliency, "saliency");
