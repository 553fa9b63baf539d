#include "kestrel/vision/device.hpp"

#include <cstdlib>
#include <kestrel/error.hpp>
#include <kestrel/log.hpp>
#include <mutex>
#include <opencv2/core/ocl.hpp>
#include <utility>
#include <vector>

namespace kestrel::vision {

namespace {

// OpenCV 4.6 makes its default OpenCL context on a GPU unless OPENCV_OPENCL_DEVICE says
// otherwise (PLATFORM:TYPE:NAME), so a runtime whose devices are all CPUs or accelerators,
// PoCL's among them, goes unused: getDefault() is empty, as with no runtime at all. Unless
// the user set the variable, when no platform has a GPU this points it at any device (":"),
// before OpenCV reads it, which is when it first makes the context (the first opencl node's
// start; cpu nodes never touch OpenCL).
void prefer_any_device_without_a_gpu() {
  static std::once_flag once;
  std::call_once(once, [] {
    if (std::getenv("OPENCV_OPENCL_DEVICE") != nullptr) return;
    std::vector<cv::ocl::PlatformInfo> platforms;
    cv::ocl::getPlatfomsInfo(platforms);
    bool gpu = false, other = false;
    for (const cv::ocl::PlatformInfo& p : platforms) {
      for (int i = 0; i < p.deviceNumber(); ++i) {
        cv::ocl::Device d;
        p.getDevice(d, i);
        (d.type() & cv::ocl::Device::TYPE_GPU ? gpu : other) = true;
      }
    }
    if (!gpu && other) setenv("OPENCV_OPENCL_DEVICE", ":", 0);
  });
}

}  // namespace

std::string opencl_device(std::string* why) {
  auto fail = [&](std::string reason) {
    if (why) *why = std::move(reason);
    return std::string();
  };
  // OpenCV's own off switch: then not even the runtime is loaded (haveOpenCL() would dlopen
  // libOpenCL and through it every ICD, PoCL and its LLVM among them). Otherwise
  // haveOpenCL() loads the runtime and asks for platforms; getDefault() makes OpenCV's
  // default context on the device OPENCV_OPENCL_DEVICE names (unset: a GPU; see above), an
  // empty Device when there is none.
  const char* config = std::getenv("OPENCV_OPENCL_DEVICE");
  if (config != nullptr && std::string(config) == "disabled")
    return fail("OPENCV_OPENCL_DEVICE is \"disabled\"");
  if (!cv::ocl::haveOpenCL()) return fail("OpenCV finds no OpenCL runtime or platform");
  try {
    prefer_any_device_without_a_gpu();
    const cv::ocl::Device& d = cv::ocl::Device::getDefault();
    if (d.ptr() == nullptr) {
      return fail(
          "OpenCV has no default OpenCL device (none found, or OPENCV_OPENCL_DEVICE "
          "disables or names none)");
    }
    if (!d.available()) return fail("the OpenCL device '" + d.name() + "' is not available");
    return d.name() + " (" + d.vendorName() + ", " + d.version() + ")";
  } catch (const cv::Exception& e) {
    return fail(std::string("OpenCL: ") + e.what());
  }
}

void DeviceParam::declare(Spec& s, std::vector<std::string> params,
                          std::function<bool(const Params&)> no_opencl, std::string why) {
  s.param("device", "cpu",
          "where the work runs: cpu (cv::Mat), opencl (cv::UMat through OpenCV's OpenCL\n"
          "kernels; an error at start without an OpenCL device), auto (opencl when there is\n"
          "a device, else cpu with a warning)")
      .choices({"cpu", "opencl", "auto"});
  if (no_opencl) {
    params.insert(params.begin(), "device");
    s.rule("device opencl: " + why, std::move(params),
           [no_opencl = std::move(no_opencl)](const Params& p) {
             return p.get<std::string>("device") != "opencl" || !no_opencl(p);
           });
  }
}

void DeviceParam::configure(const Params& p, bool opencl_path) {
  const auto d = p.get<std::string>("device");
  want_ = d == "cpu" ? Want::kCpu : d == "opencl" ? Want::kOpenCL : Want::kAuto;
  opencl_path_ = opencl_path;
}

Device DeviceParam::start(Context& ctx) {
  device_ = Device::kCpu;
  std::string name;
  if (want_ == Want::kAuto && !opencl_path_) {
    ctx.log().info("device auto: cpu, these params have no OpenCL path");
  } else if (want_ != Want::kCpu) {
    std::string why;
    name = opencl_device(&why);
    if (!name.empty()) {
      device_ = Device::kOpenCL;
      use_here();
    } else if (want_ == Want::kOpenCL) {
      throw Error(ErrorCode::kNode, ctx.log().prefix() + "device opencl: " + why);
    } else {
      ctx.log().warn("device auto: no OpenCL device, running on the cpu (" + why + ")");
    }
  }
  const std::string used = device_ == Device::kCpu ? "cpu" : "opencl: " + name;
  ctx.log().info("device " + used);
  ctx.metric("device", used);
  return device_;
}

void DeviceParam::use_here() {
  if (!cv::ocl::useOpenCL()) cv::ocl::setUseOpenCL(true);
}

}  // namespace kestrel::vision
