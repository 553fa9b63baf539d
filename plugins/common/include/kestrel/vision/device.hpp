// The `device` param of the image nodes that OpenCV's transparent API (cv::UMat) can run
// through OpenCL: blur, morphology, threshold, canny, grayscale, saliency.
//
// cpu runs the node's cv::Mat path, exactly as without the param. opencl uploads the frame
// into a cv::UMat, runs the same cv:: call on it (OpenCV dispatches to its OpenCL kernel) and
// downloads the result into the node's reused output Mat. auto is opencl when an OpenCL
// device is there (and the node's params have an OpenCL path), cpu otherwise, with a warning.
//
// OpenCV 4.6's on/off switch (cv::ocl::setUseOpenCL) is per thread, not per process: it
// lives in the thread's CoreTLSData, and its first read on a thread comes from the default
// OpenCL context. cv::Mat calls never take the OpenCL path whatever it says (CV_OCL_RUN
// needs a UMat destination), so a cpu node stays on the CPU beside an opencl one without
// touching the switch; an opencl node turns it on for the thread that calls process
// (use_here()), since with the pipelined and pool executors that is not the one that ran
// start.
#pragma once

#include <functional>
#include <kestrel/context.hpp>
#include <kestrel/params.hpp>
#include <kestrel/spec.hpp>
#include <opencv2/core/mat.hpp>
#include <string>
#include <vector>

namespace kestrel::vision {

/// Where a node's image work runs.
enum class Device { kCpu, kOpenCL };

/// The OpenCL device OpenCV uses: a GPU if there is one, else (when OPENCV_OPENCL_DEVICE is
/// unset) any device, such as PoCL's CPU device, where OpenCV alone would take none. Returns "NAME
/// (VENDOR, OpenCL x.y)", or "" when there is none (no OpenCL runtime, no ICD,
/// OPENCV_OPENCL_DEVICE=disabled, or the device is unavailable). `why` (when not null) gets the
/// reason for "".
std::string opencl_device(std::string* why = nullptr);

/// A node's `device` param, declared in describe, read in configure, resolved in start.
///
/// @code
/// static void describe(kestrel::Spec& s) { ...; kestrel::vision::DeviceParam::declare(s); }
/// void configure(const kestrel::Params& p) override { device_.configure(p); }
/// void start() override { device_.start(context()); }
/// void process(kestrel::Context& ctx) override {
///   if (device_.opencl()) { kestrel::vision::DeviceParam::use_here(); /* UMat path */ }
///   else { /* Mat path */ }
/// }
/// @endcode
class DeviceParam {
 public:
  /// Declares `device` (cpu | opencl | auto, default cpu). When the node has no OpenCL path
  /// for some params, `no_opencl` says which (true: none), reading `params`; a rule then
  /// refuses `device: opencl` with them at validate time, saying `why`.
  static void declare(Spec& s, std::vector<std::string> params = {},
                      std::function<bool(const Params&)> no_opencl = {}, std::string why = "");
  /// Reads the param. `opencl_path` false: these params have no OpenCL path, and auto
  /// resolves to cpu (the rule of declare refuses opencl before this).
  void configure(const Params& p, bool opencl_path = true);
  /// Resolves the device: opencl without an OpenCL device throws Error(kNode) naming the
  /// node; auto without one falls back to cpu with a warning. Logs the device used (info,
  /// with the OpenCL device's name and vendor) and publishes it as the node's metric
  /// `device` ("cpu" or "opencl: NAME (VENDOR, ...)"), which the run report carries.
  Device start(Context& ctx);
  bool opencl() const { return device_ == Device::kOpenCL; }
  Device device() const { return device_; }
  /// On the opencl path, before the UMat calls: OpenCV's switch on for this thread (a
  /// thread-local read when it is on already).
  static void use_here();

 private:
  enum class Want { kCpu, kOpenCL, kAuto };
  Want want_ = Want::kCpu;
  bool opencl_path_ = true;
  Device device_ = Device::kCpu;
};

/// The opencl path of a one-in, one-out op: uploads `in` into a UMat the context keeps
/// (scratch<cv::UMat> 0; its device buffer is reused from frame to frame), runs
/// `op(src, dst)` on UMats (dst: scratch<cv::UMat> 1), downloads dst into `out` (a reused
/// output Mat of the same size keeps its block).
template <class Op>
void on_umat(Context& ctx, const cv::Mat& in, cv::Mat& out, Op&& op) {
  DeviceParam::use_here();
  cv::UMat& src = ctx.scratch<cv::UMat>(0);
  cv::UMat& dst = ctx.scratch<cv::UMat>(1);
  in.copyTo(src);
  op(src, dst);
  dst.copyTo(out);
}

}  // namespace kestrel::vision
