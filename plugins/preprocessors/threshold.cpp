#include <kestrel/plugin.hpp>
#include <kestrel/vision/gray.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// Thesis §2.3, Table 2.5 step 2 (Otsu binarisation), with a fixed level and OpenCV's
// adaptive thresholds beside it.
class Threshold final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Binarises the gray channel (colour frames are converted, BT.601): binary gives 255\n"
        "where a pixel is above the threshold, binary_inv where it is not. The threshold is\n"
        "`level` (fixed), Otsu's level of the frame's histogram (otsu; published as the\n"
        "metric otsu_level, the last frame's), or per pixel the mean (adaptive_mean) or\n"
        "Gaussian-weighted mean (adaptive_gaussian) of its block_size x block_size\n"
        "neighbourhood minus c.\n"
        "  {\"id\": \"bin\", \"type\": \"threshold\", \"inputs\": {\"image\": \"gray.image\"},\n"
        "   \"params\": {\"method\": \"otsu\", \"type\": \"binary_inv\"}}");
    s.input<kestrel::Image>("image").encodings({"mono8", "bgr8", "rgb8"});
    s.output<kestrel::Image>("mask").follows("image").encodings({"mono8"}).doc(
        "0 / 255, the input's size");
    s.param("method", "otsu", "how the threshold is chosen")
        .choices({"fixed", "otsu", "adaptive_mean", "adaptive_gaussian"});
    s.param("type", "binary", "binary: 255 above the threshold; binary_inv: 255 at or below")
        .choices({"binary", "binary_inv"});
    s.param<int>("level", 128, "the threshold of method fixed").range(0, 255);
    s.param<int>("block_size", 11, "adaptive: neighbourhood width in pixels, odd").range(3, 255);
    s.param<double>("c", 2.0, "adaptive: subtracted from the neighbourhood mean").range(-255, 255);
    s.rule("block_size is odd with the adaptive methods", {"block_size", "method"},
           [](const kestrel::Params& p) {
             return p.get<std::string>("method").rfind("adaptive", 0) != 0 ||
                    p.get<int>("block_size") % 2 == 1;
           });
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override {
    const auto m = p.get<std::string>("method");
    method_ = m == "fixed" ? kFixed : m == "otsu" ? kOtsu : m == "adaptive_mean" ? kMean : kGauss;
    inverse_ = p.get<std::string>("type") == "binary_inv";
    level_ = p.get<int>("level");
    block_ = p.get<int>("block_size");
    c_ = p.get<double>("c");
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    const cv::Mat& gray = kestrel::vision::gray_of(*in, ctx.scratch<cv::Mat>(), "threshold");
    auto out = ctx.reuse<kestrel::Image>("mask");  // a frame of the same size keeps its block
    const int type = inverse_ ? cv::THRESH_BINARY_INV : cv::THRESH_BINARY;
    if (method_ == kFixed) {
      cv::threshold(gray, out->mat, level_, 255, type);
    } else if (method_ == kOtsu) {
      const double level = cv::threshold(gray, out->mat, 0, 255, type | cv::THRESH_OTSU);
      ctx.metric("otsu_level", level);
    } else {
      cv::adaptiveThreshold(
          gray, out->mat, 255,
          method_ == kMean ? cv::ADAPTIVE_THRESH_MEAN_C : cv::ADAPTIVE_THRESH_GAUSSIAN_C, type,
          block_, c_);
    }
    out->encoding = "mono8";
    ctx.emit("mask", std::move(out));
  }

 private:
  enum Method { kFixed, kOtsu, kMean, kGauss };
  Method method_ = kOtsu;
  bool inverse_ = false;
  int level_ = 128, block_ = 11;
  double c_ = 2;
};

}  // namespace

KESTREL_NODE(Threshold, "threshold");
