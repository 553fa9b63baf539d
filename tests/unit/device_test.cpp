// The `device` param (plugins/common device.hpp) on the image nodes: the cpu (cv::Mat) and
// opencl (cv::UMat through OpenCV's OpenCL kernels) paths agree on one small synthetic frame
// each, and opencl without an OpenCL device fails at start naming the node while auto falls
// back to the cpu with a warning. CI's OpenCL device is PoCL on the CPU (.ci/install-deps);
// each kernel is compiled on first use, so one small frame per node.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/device.hpp>
#include <opencv2/imgproc.hpp>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;
using testing::StartsWith;

namespace {

// 96x64 bgr8: a diagonal gradient, a bright disc, a dark bar and uniform noise (fixed seed).
cv::Mat scene() {
  cv::Mat m(64, 96, CV_8UC3);
  for (int y = 0; y < m.rows; ++y)
    for (int x = 0; x < m.cols; ++x) m.at<cv::Vec3b>(y, x) = cv::Vec3b(x + y, 2 * x, 150 - y);
  cv::circle(m, {60, 30}, 14, {230, 220, 240}, cv::FILLED);
  cv::rectangle(m, {10, 40}, {40, 50}, {20, 30, 10}, cv::FILLED);
  cv::Mat noise(m.size(), CV_8UC3);
  cv::RNG rng(7);
  rng.fill(noise, cv::RNG::UNIFORM, 0, 30);
  m += noise;
  return m;
}

// What one node emits on `port` for `frame`.
cv::Mat run(const std::string& type, nlohmann::json params, const cv::Mat& frame,
            const std::string& encoding, const std::string& port, std::string* device = nullptr) {
  Harness h(type, params);
  h.input("image", kestrel::Image{frame, encoding});
  h.process();
  auto out = h.outputs<kestrel::Image>(port);
  if (out.size() != 1) throw std::runtime_error(type + ": no output on " + port);
  if (device) *device = h.metrics().value("device", "");
  return out[0]->mat.clone();
}

struct Diff {
  double max = 0;      // largest |cpu - opencl|, gray levels
  double changed = 0;  // share of pixels that differ at all
};
Diff diff(const cv::Mat& a, const cv::Mat& b) {
  EXPECT_EQ(a.size(), b.size());
  EXPECT_EQ(a.type(), b.type());
  cv::Mat d;
  cv::absdiff(a, b, d);
  Diff r;
  cv::minMaxLoc(d.reshape(1), nullptr, &r.max);
  r.changed = static_cast<double>(cv::countNonZero(d.reshape(1))) /
              static_cast<double>(d.total() * d.channels());
  return r;
}

// Runs `type` with `params` on cpu and on opencl and returns how far apart they are; the
// opencl run must report an OpenCL device.
Diff cpu_vs_opencl(const std::string& type, nlohmann::json params, const cv::Mat& frame,
                   const std::string& encoding, const std::string& port) {
  params["device"] = "cpu";
  std::string used;
  const cv::Mat cpu = run(type, params, frame, encoding, port, &used);
  EXPECT_EQ(used, "cpu");
  params["device"] = "opencl";
  const cv::Mat ocl = run(type, params, frame, encoding, port, &used);
  EXPECT_THAT(used, StartsWith("opencl: "));
  const Diff d = diff(cpu, ocl);
  // In the XML of --gtest_output, to re-measure the tolerances on another device.
  const std::string what = type + " " + params.dump();
  testing::Test::RecordProperty(what + " max", std::to_string(d.max));
  testing::Test::RecordProperty(what + " changed", std::to_string(d.changed));
  return d;
}

class DeviceAgreement : public testing::Test {
 protected:
  void SetUp() override {
    std::string why;
    if (kestrel::vision::opencl_device(&why).empty()) GTEST_SKIP() << "no OpenCL device: " << why;
  }
  const cv::Mat bgr_ = scene();
  cv::Mat gray() const {
    cv::Mat g;
    cv::cvtColor(bgr_, g, cv::COLOR_BGR2GRAY);
    return g;
  }
};

// Tolerances: what each check allows, and in brackets what PoCL 3.1 on x86_64 (OpenCV 4.6)
// gives; the measured values are also properties in --gtest_output's XML.
TEST_F(DeviceAgreement, Grayscale) {
  // Both round fixed-point BT.601 sums: <= 1 gray level (identical).
  auto d = cpu_vs_opencl("grayscale", {}, bgr_, "bgr8", "image");
  EXPECT_LE(d.max, 1);
}

TEST_F(DeviceAgreement, Blur) {
  // Gaussian: the OpenCL kernel sums in float, the CPU in fixed point: <= 1 gray level
  // (1, on 0.2% of the values).
  auto d = cpu_vs_opencl("blur", {{"method", "gaussian"}, {"size", 5}}, bgr_, "bgr8", "image");
  EXPECT_LE(d.max, 1);
  // Median: a rank, the same pixel on both (identical).
  d = cpu_vs_opencl("blur", {{"method", "median"}, {"size", 5}}, gray(), "mono8", "image");
  EXPECT_EQ(d.max, 0);
  // Bilateral: exp() weights in float on both, summed in another order: <= 1 gray level
  // (identical).
  d = cpu_vs_opencl("blur", {{"method", "bilateral"}, {"size", 5}, {"sigma", 3}}, gray(), "mono8",
                    "image");
  EXPECT_LE(d.max, 1);
}

TEST_F(DeviceAgreement, Morphology) {
  // min and max of the same pixels: identical (identical).
  auto d = cpu_vs_opencl("morphology", {{"op", "open"}, {"shape", "ellipse"}, {"size", 5}}, bgr_,
                         "bgr8", "image");
  EXPECT_EQ(d.max, 0);
  d = cpu_vs_opencl("morphology", {{"op", "gradient"}, {"size", 3}}, gray(), "mono8", "image");
  EXPECT_EQ(d.max, 0);
}

TEST_F(DeviceAgreement, Threshold) {
  // Otsu: the level from the same histogram, so the same mask, from a colour frame too
  // (the gray conversion agrees within 1 level, which can move pixels at the level: <= 0.5%;
  // identical).
  auto d = cpu_vs_opencl("threshold", {{"method", "otsu"}}, gray(), "mono8", "mask");
  EXPECT_EQ(d.max, 0);
  d = cpu_vs_opencl("threshold", {{"method", "otsu"}, {"type", "binary_inv"}}, bgr_, "bgr8",
                    "mask");
  EXPECT_LE(d.changed, 0.005);
  d = cpu_vs_opencl("threshold", {{"method", "fixed"}, {"level", 120}}, gray(), "mono8", "mask");
  EXPECT_EQ(d.max, 0);
}

TEST_F(DeviceAgreement, Canny) {
  // Integer Sobel on both; hysteresis in another order can only differ at ties: <= 0.5% of
  // the pixels (identical).
  auto d = cpu_vs_opencl("canny", {{"low", 50}, {"high", 150}}, gray(), "mono8", "edges");
  EXPECT_LE(d.changed, 0.005);
}

TEST_F(DeviceAgreement, SaliencySpectralResidual) {
  // Contrib's in double on the CPU, ours in float through OpenCL, each resize rounding its own
  // way: the 8-bit maps correlate >= 0.999 and are <= 3 gray levels apart (0.99999; 1 level,
  // on 2.6% of the pixels).
  nlohmann::json p = {{"method", "spectral_residual"}};
  p["device"] = "cpu";
  const cv::Mat cpu = run("saliency", p, bgr_, "bgr8", "map");
  p["device"] = "opencl";
  std::string used;
  const cv::Mat ocl = run("saliency", p, bgr_, "bgr8", "map", &used);
  EXPECT_THAT(used, StartsWith("opencl: "));
  cv::Mat a, b;
  cpu.convertTo(a, CV_64F);
  ocl.convertTo(b, CV_64F);
  cv::Scalar ma, sa, mb, sb;
  cv::meanStdDev(a, ma, sa);
  cv::meanStdDev(b, mb, sb);
  const double corr = cv::mean((a - ma[0]).mul(b - mb[0]))[0] / (sa[0] * sb[0]);
  const Diff d = diff(cpu, ocl);
  RecordProperty("saliency corr", std::to_string(corr));
  RecordProperty("saliency max", std::to_string(d.max));
  RecordProperty("saliency changed", std::to_string(d.changed));
  EXPECT_GE(corr, 0.999);
  EXPECT_LE(d.max, 3);
}

// The runner with OpenCV's device selection disabled (OPENCV_OPENCL_DEVICE=disabled: OpenCV
// then creates no OpenCL context, as on a machine without a device), on a two-node graph.
// The helper then loads no OpenCL runtime either: under LeakSanitizer, a runner that had
// PoCL loaded by dlopen (its LLVM with thread-local storage) crashed at exit in LSan's tracer
// ("Tracer caught signal 11", as tests/CMakeLists.txt describes for cv::dnn's libraries).
kestrel::test::Command run_without_opencl(const std::string& device, const std::string& name) {
  auto dir = kestrel::test::scratch_dir(name);
  std::ofstream(dir / "g.json") << R"({"nodes": [
    {"id": "camera", "type": "test_pattern", "params": {"width": 32, "height": 24, "count": 2, "encoding": "bgr8"}},
    {"id": "smooth", "type": "blur", "inputs": {"image": "camera.image"}, "params": {"device": ")"
                                << device << R"("}}]})";
  return kestrel::test::run_command("OPENCV_OPENCL_DEVICE=disabled " + std::string(KESTREL_RUNNER) +
                                    " run " + (dir / "g.json").string() + " --log-level info");
}

TEST(Device, OpenclWithoutADeviceFailsAtStartNamingTheNode) {
  auto c = run_without_opencl("opencl", "device_opencl");
  EXPECT_NE(c.status, 0) << c.out;
  EXPECT_THAT(c.out, HasSubstr("node 'smooth' (blur): device opencl: OPENCV_OPENCL_DEVICE is "
                               "\"disabled\""));
}

TEST(Device, AutoWithoutADeviceFallsBackToTheCpuWithAWarning) {
  auto c = run_without_opencl("auto", "device_auto");
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_THAT(c.out, HasSubstr("[warning] node 'smooth' (blur): device auto: no OpenCL device, "
                               "running on the cpu"));
  EXPECT_THAT(c.out, HasSubstr("node 'smooth' (blur): device cpu"));
}

TEST(Device, CpuIsTheDefaultAndTouchesNoOpenCL) {
  Harness h("blur");
  h.input("image", kestrel::Image{cv::Mat(8, 8, CV_8UC1, cv::Scalar(9)), "mono8"});
  h.process();
  EXPECT_EQ(h.metrics().value("device", ""), "cpu");
  EXPECT_EQ(h.outputs<kestrel::Image>("image")[0]->mat.at<std::uint8_t>(4, 4), 9);
}

TEST(Device, OpenclIsRefusedAtValidateWhereOpenCVHasNoKernel) {
  try {
    Harness h("threshold", {{"method", "adaptive_mean"}, {"device", "opencl"}});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("breaks rule 'device opencl: method fixed or otsu"));
  }
  try {
    Harness h("blur", {{"method", "median"}, {"size", 7}, {"device", "opencl"}});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("breaks rule 'device opencl: median takes size 3 or 5"));
  }
  EXPECT_THROW(Harness("blur", {{"device", "gpu"}}), kestrel::Error);  // not a choice
  // auto with such params is the cpu, without asking for a device.
  Harness h("threshold", {{"method", "adaptive_mean"}, {"device", "auto"}});
  h.input("image", kestrel::Image{cv::Mat(8, 8, CV_8UC1, cv::Scalar(9)), "mono8"});
  h.process();
  EXPECT_EQ(h.metrics().value("device", ""), "cpu");
}

}  // namespace
