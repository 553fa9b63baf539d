// The built-in payload types every plugin can use.
#pragma once

#include <Eigen/Core>
#include <Eigen/Geometry>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

#include "kestrel/buffer_pool.hpp"
#include "kestrel/packet.hpp"

namespace kestrel {

/// For Recycle<T>::prepare of a type holding a Mat: drops `m`'s block when anything else may
/// still share it (a shallow copy or an ROI a reader kept after dropping the packet; a Mat
/// over memory it does not own: one made over user data, or one whose UMatData says
/// USER_ALLOCATED, such as a view of a received DDS sample), so that the next create()
/// allocates a fresh one instead of writing into it. A block the Mat alone holds is kept for
/// create() to reuse.
inline void release_if_shared(cv::Mat& m) {
  if (!m.data) return;
  // Acquire: pairs with the release of the reader's decrement, so that its last read of the
  // pixels happens before the next writer's.
  if (!m.u || (m.u->flags & cv::UMatData::USER_ALLOCATED) ||
      __atomic_load_n(&m.u->refcount, __ATOMIC_ACQUIRE) > 1)
    m.release();
}

/// A frame. `encoding` names the layout: "bgr8", "rgb8", "mono8", "mono16", "f32".
struct Image {
  cv::Mat mat;
  std::string encoding = "bgr8";
};

/// A depth map in metres (CV_32F); 0 or NaN where unknown.
struct Depth {
  cv::Mat metres;
};

/// Regions of interest in the coordinates of a frame of `frame_size`.
struct Rois {
  std::vector<cv::Rect> boxes;
  cv::Size frame_size;
};

/// A feature vector and the region it was computed from (empty roi: the whole frame).
struct Features {
  Eigen::VectorXf values;
  cv::Rect roi;
  int label = -1;  ///< known class of the sample, -1 when unknown (used in training)
};

/// One detection: class, confidence, box in frame pixels.
struct Detection {
  int label = -1;
  std::string name;
  float score = 0.0f;
  cv::Rect2f box;
};

/// All detections of one frame, and optionally a heat map (CV_32F) over the frame.
struct Detections {
  std::vector<Detection> items;
  cv::Size frame_size;
  cv::Mat heat_map;
};

/// A body-frame velocity command: forward vx, right vy, down vz (m/s) and yaw rate (rad/s).
struct VelocitySetpoint {
  double vx = 0, vy = 0, vz = 0, yaw_rate = 0;
};

/// Vehicle attitude in radians.
struct Attitude {
  double roll = 0, pitch = 0, yaw = 0;
};

/// Position (m) and orientation in a world frame.
struct Pose {
  Eigen::Vector3d position = Eigen::Vector3d::Zero();
  Eigen::Quaterniond orientation = Eigen::Quaterniond::Identity();
};

}  // namespace kestrel

// A pooled payload's Mats are dropped when shared (see Recycle): the others keep their blocks.
template <>
struct kestrel::Recycle<kestrel::Image> {
  static void prepare(kestrel::Image& v) { kestrel::release_if_shared(v.mat); }
};
template <>
struct kestrel::Recycle<kestrel::Depth> {
  static void prepare(kestrel::Depth& v) { kestrel::release_if_shared(v.metres); }
};
template <>
struct kestrel::Recycle<kestrel::Detections> {
  static void prepare(kestrel::Detections& v) { kestrel::release_if_shared(v.heat_map); }
};

KESTREL_TYPE(kestrel::Image, "image");
KESTREL_TYPE(kestrel::Depth, "depth");
KESTREL_TYPE(kestrel::Rois, "rois");
KESTREL_TYPE(kestrel::Features, "features");
KESTREL_TYPE(kestrel::Detections, "detections");
KESTREL_TYPE(kestrel::VelocitySetpoint, "velocity");
KESTREL_TYPE(kestrel::Attitude, "attitude");
KESTREL_TYPE(kestrel::Pose, "pose");
