// A hall of textured poles and boxes seen by a stereo camera: the world behind the
// synthetic_stereo source (thesis ch. 3), kept here so tests and benchmarks render the same
// pairs without the framework.
//
// World frame NED: north, east, down, the floor at down = 0 and the hall's walls at
// |north|, |east| = half_side_m. Body frame: x forward, y right, z down, from the world by
// R = R_roll R_pitch R_yaw (ZYX, thesis eq. 3.7). The camera looks along the body's x axis;
// its image axes are the body's y (right) and z (down).
#pragma once

#include <cstdint>
#include <limits>
#include <kestrel/vision/stereo.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace kestrel::vision {

/// A vertical prism standing on the floor: a pole (circle) or a box (rectangle, turned by
/// `yaw` about the vertical).
struct SceneObject {
  enum class Shape { kPole, kBox };
  Shape shape = Shape::kPole;
  cv::Point2d centre;       ///< north, east (m)
  double radius_m = 0.1;    ///< pole
  cv::Point2d half_m;       ///< box: half sizes along its own north and east axes
  double yaw = 0;           ///< box: rotation from north towards east (rad)
  double height_m = 3.0;    ///< top above the floor
  float albedo = 0.7f;      ///< brightness of its texture, 0-1
  int texture_offset = 0;   ///< where its texture starts, so that no two objects look alike
};

/// Where the camera (the left one of a pair) is and how it is turned.
struct CameraPose {
  double north = 0, east = 0, height = 1.0;  ///< m; height above the floor
  double yaw = 0, pitch = 0, roll = 0;       ///< rad, ZYX
};

/// A camera pose's rotation, world (NED) to body (x forward, y right, z down): eq. (3.7).
cv::Matx33d world_to_body(double roll, double pitch, double yaw);

struct StereoSceneSettings {
  std::string layout = "field";  ///< field, pair, landmark (see StereoScene::StereoScene)
  std::uint64_t seed = 1;
  double half_side_m = 30.0;     ///< the hall's walls
  int obstacles = 14;            ///< field: how many
  double field_start_m = 4.0;    ///< field: nearest obstacle ahead of the start
  double field_length_m = 30.0;  ///< field: depth of the obstacle band
  double field_width_m = 5.0;    ///< field: half width of the band
  double min_gap_m = 1.4;        ///< field: free space left between any two obstacles
  double object_height_m = 3.0;  ///< taller than the flight height: no tops in view
};

/// The buffers of StereoScene::render, kept from frame to frame by the caller.
struct StereoRenderWork {
  std::vector<double> hits;  // the sorted entries of one horizontal ray
  // A level camera: every column's ray direction, entries (column_hits from
  // column_start[x] to column_start[x + 1]), wall depth and which wall, so that rows are
  // rendered in memory order.
  std::vector<cv::Vec2d> column_dir;
  std::vector<double> column_hits, column_wall;
  std::vector<std::size_t> column_start;
  std::vector<std::uint8_t> column_north_south;
  cv::Mat noise;  // CV_16S
};

class StereoScene {
 public:
  /// Places the objects from `s.seed`. field: `obstacles` poles and boxes scattered ahead
  /// of the start (north) over field_length_m x 2 field_width_m, at least min_gap_m apart.
  /// pair: two poles, A 4 m ahead and B 2 m behind and 1 m right of it. landmark: one box
  /// 5 m ahead. Textures are built from the seed too.
  explicit StereoScene(const StereoSceneSettings& s);

  /// Renders the view of a camera at `pose` shifted `offset_m` along its own right axis (0:
  /// the left camera, the baseline: the right one) into `gray` (mono8, cam.size), with
  /// Gaussian noise of `noise_sigma` gray levels from `rng`, and its z-depth (CV_32F, m)
  /// into `depth` when not null. A level camera (roll = pitch = 0) takes a faster path: the
  /// horizontal ray of a column is shared by all its rows.
  void render(const CameraPose& pose, const StereoCamera& cam, double offset_m,
              double noise_sigma, cv::RNG& rng, cv::Mat& gray, cv::Mat* depth,
              StereoRenderWork& work) const;

  /// Distance in the horizontal plane from (north, east) to the nearest object's surface
  /// (negative inside one).
  double clearance(cv::Point2d p) const;

  const std::vector<SceneObject>& objects() const { return objects_; }
  const StereoSceneSettings& settings() const { return s_; }

 private:
  struct Hit;
  float shade(const Hit& h) const;

  StereoSceneSettings s_;
  std::vector<SceneObject> objects_;
  cv::Mat texture_;  // CV_32F, tileable, kTexture x kTexture texels of kTexel metres
};

/// What a simulated stereo flight really was at one frame.
struct StereoTruth {
  double time_s = 0;        ///< simulated time of the frame
  CameraPose pose;          ///< the left camera's
  double clearance_m = 0;   ///< from the camera's centre to the nearest object surface
  /// pair layout: the turn (rad, + right) after which A and B stand side by side, as seen by
  /// the camera (eq. 3.1's delta yaw, from the true positions); NaN in other layouts.
  double pair_delta_yaw = std::numeric_limits<double>::quiet_NaN();
  /// landmark layout: the centre of the landmark's face towards the start, world NED.
  cv::Point3d landmark;
};

}  // namespace kestrel::vision

KESTREL_TYPE(kestrel::vision::StereoTruth, "vision.stereo_truth");
