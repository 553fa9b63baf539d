// Payload types of the stereo flight stack (thesis ch. 3): the geometry of a rectified pair,
// the objects segmented from a depth map, and a simulator's truth.
#pragma once

#include <cmath>
#include <cstdint>
#include <kestrel/error.hpp>
#include <string>
#include <kestrel/types.hpp>
#include <opencv2/core.hpp>
#include <vector>

namespace kestrel::vision {

/// The geometry of a rectified stereo pair: what a disparity means in metres. Left camera
/// frame: x right, y down, z forward (the optical axis).
struct StereoCamera {
  double focal_px = 0;    ///< rectified focal length, pixels (both axes)
  cv::Point2d principal;  ///< rectified principal point of the left image, pixels
  double baseline_m = 0;  ///< distance between the two optical centres
  cv::Size size;          ///< rectified image size

  /// Depth in metres of a disparity in pixels: f B / d; 0 for d <= 0 (unknown).
  double depth(double disparity_px) const {
    return disparity_px > 0 ? focal_px * baseline_m / disparity_px : 0.0;
  }
  /// Horizontal field of view, radians.
  double hfov() const { return 2 * std::atan(size.width / (2 * focal_px)); }
};

/// Throws kestrel::Error (kNode) naming frame `seq` when `c` cannot turn pixels into metres:
/// no focal length or size, or (with `baseline`) no baseline. A `stereo` source without a
/// calibration emits such a camera.
inline void require_geometry(const StereoCamera& c, std::uint64_t seq, bool baseline) {
  if (c.focal_px > 0 && !c.size.empty() && (!baseline || c.baseline_m > 0)) return;
  throw kestrel::Error(kestrel::ErrorCode::kNode,
                       "frame " + std::to_string(seq) + ": the camera has no geometry (focal_px " +
                           std::to_string(c.focal_px) + ", baseline_m " +
                           std::to_string(c.baseline_m) + ", size " +
                           std::to_string(c.size.width) + "x" + std::to_string(c.size.height) +
                           "): is the stereo source calibrated?");
}

/// Throws kestrel::Error (kNode) naming `what` and frame `seq` unless `m` is a depth map in
/// metres, one float channel.
inline void require_metres(const cv::Mat& m, const char* what, std::uint64_t seq) {
  if (m.type() == CV_32FC1) return;
  throw kestrel::Error(kestrel::ErrorCode::kNode, "frame " + std::to_string(seq) + ": " + what +
                                                      " is not a depth map in metres (one "
                                                      "float channel, CV_32F)");
}

/// One object segmented from a depth map.
struct DepthObject {
  std::vector<cv::Point> contour;  ///< outer border, frame pixels
  cv::Rect box;                    ///< bounding box of the contour
  double depth_m = 0;              ///< the object's depth (object_depth: histogram mode)
  double x_m = 0;                  ///< lateral offset of the box centre at that depth, right +
  int pixels = 0;                  ///< valid depth pixels inside the contour
  double true_depth_m = 0;         ///< from a wired truth map (its median inside); 0: none
};

/// The objects of one frame, nearest first.
struct DepthObjects {
  std::vector<DepthObject> items;
  cv::Size frame_size;
};

/// yaw_setpoint's view of a pair of objects A and B (thesis eq. 3.1-3.3).
struct PairYaw {
  bool valid = false;    ///< two objects were seen
  double delta_yaw = 0;  ///< rad, + right: the turn after which A and B stand side by side
  double d_ab = 0;       ///< distance between A and B, m
  double x_ab = 0;       ///< its component along the image's x axis, m
  double radius_m = 0;   ///< r of eq. 3.2: the orbit that keeps the pair in view
};

}  // namespace kestrel::vision

KESTREL_TYPE(kestrel::vision::StereoCamera, "vision.stereo_camera");
KESTREL_TYPE(kestrel::vision::DepthObjects, "vision.depth_objects");
KESTREL_TYPE(kestrel::vision::PairYaw, "vision.pair_yaw");
