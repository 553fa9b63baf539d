#include <algorithm>
#include <cfloat>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/device.hpp>
#include <kestrel/vision/gray.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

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
        "neighbourhood minus c. device opencl (fixed, otsu): the gray conversion, the\n"
        "histogram and the binarisation run as OpenCV's OpenCL kernels on a cv::UMat, Otsu's\n"
        "level is picked from the 256 downloaded counts; OpenCV 4.6 has no OpenCL\n"
        "adaptiveThreshold, so the adaptive methods are refused with opencl.\n"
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
    kestrel::vision::DeviceParam::declare(
        s, {"method"},
        [](const kestrel::Params& p) {
          return p.get<std::string>("method").rfind("adaptive", 0) == 0;
        },
        "method fixed or otsu (OpenCV 4.6's adaptiveThreshold runs on the CPU only)");
    s.reentrant();
  }
  void start() override { device_.start(context()); }
  void configure(const kestrel::Params& p) override {
    const auto m = p.get<std::string>("method");
    method_ = m == "fixed" ? kFixed : m == "otsu" ? kOtsu : m == "adaptive_mean" ? kMean : kGauss;
    inverse_ = p.get<std::string>("type") == "binary_inv";
    level_ = p.get<int>("level");
    block_ = p.get<int>("block_size");
    c_ = p.get<double>("c");
    device_.configure(p, method_ == kFixed || method_ == kOtsu);
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    if (device_.opencl()) return process_opencl(ctx, *in);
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
  // cv::threshold on a UMat has an OpenCL kernel for a given level only (with THRESH_OTSU
  // OpenCV 4.6 downloads and runs on the CPU): Otsu's level comes from the frame's
  // histogram, computed by calcHist's OpenCL kernel.
  void process_opencl(kestrel::Context& ctx, const kestrel::Image& in) {
    kestrel::vision::check_8bit(in, "threshold");
    auto out = ctx.reuse<kestrel::Image>("mask");
    const int type = inverse_ ? cv::THRESH_BINARY_INV : cv::THRESH_BINARY;
    kestrel::vision::on_umat(ctx, in.mat, out->mat, [&](const cv::UMat& src, cv::UMat& dst) {
      const cv::UMat* gray = &src;
      if (src.channels() == 3) {
        cv::UMat& g = ctx.scratch<cv::UMat>(2);
        cv::cvtColor(src, g, in.encoding == "bgr8" ? cv::COLOR_BGR2GRAY : cv::COLOR_RGB2GRAY);
        gray = &g;
      }
      double level = level_;
      if (method_ == kOtsu) {
        cv::UMat& hist = ctx.scratch<cv::UMat>(3);
        cv::calcHist(std::vector<cv::UMat>{*gray}, {0}, cv::noArray(), hist, {256}, {0, 256});
        cv::Mat& counts = ctx.scratch<cv::Mat>(1);
        hist.copyTo(counts);
        level = otsu_level(counts, static_cast<double>(gray->total()));
        ctx.metric("otsu_level", level);
      }
      cv::threshold(*gray, dst, level, 255, type);
    });
    out->encoding = "mono8";
    ctx.emit("mask", std::move(out));
  }

  // Otsu (1979): the level that maximises the between-class variance q1 q2 (mu1 - mu2)^2 of
  // the histogram `counts` (256 floats) of `n` pixels; the same sums as OpenCV's own.
  static double otsu_level(const cv::Mat& counts, double n) {
    double mu = 0;
    for (int i = 0; i < 256; ++i) mu += i * static_cast<double>(counts.at<float>(i));
    mu /= n;
    double mu1 = 0, q1 = 0, best = 0, level = 0;
    for (int i = 0; i < 256; ++i) {
      const double p_i = counts.at<float>(i) / n;
      mu1 *= q1;
      q1 += p_i;
      const double q2 = 1. - q1;
      if (std::min(q1, q2) < FLT_EPSILON || std::max(q1, q2) > 1. - FLT_EPSILON) continue;
      mu1 = (mu1 + i * p_i) / q1;
      const double mu2 = (mu - q1 * mu1) / q2;
      const double sigma = q1 * q2 * (mu1 - mu2) * (mu1 - mu2);
      if (sigma > best) {
        best = sigma;
        level = i;
      }
    }
    return level;
  }

  enum Method { kFixed, kOtsu, kMean, kGauss };
  Method method_ = kOtsu;
  bool inverse_ = false;
  int level_ = 128, block_ = 11;
  double c_ = 2;
  kestrel::vision::DeviceParam device_;
};

}  // namespace

KESTREL_NODE(Threshold, "threshold");
