// A textured floor seen by a downward camera, with a cap and distractor objects on it: the
// world behind the synthetic_floor source, kept here so benchmarks can render the same frames
// without the framework.
#pragma once

#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

namespace kestrel::vision {

struct SceneSettings {
  double pixels_per_metre = 140.8;  ///< on the floor, from altitude and field of view
  double world_m = 12.0;            ///< side of the square floor, centred on the origin
  double distractors_per_m2 = 1.0;  ///< dark non-cap objects baked into the floor
  double cap_diameter_m = 0.2;      ///< crown diameter; the visor adds 0.35 of it in front
  std::uint64_t seed = 1;
};

/// A cap on the floor: position of the crown centre (m, world x right / y down on screen) and
/// the direction its visor points (radians, counter-clockwise on screen from +x).
struct CapPose {
  cv::Point2d position;
  double heading = 0;
};

/// One dark object of the floor that is not a cap.
struct Distractor {
  cv::Point2d position;  ///< centre, m
  double radius_m = 0;   ///< radius of its bounding circle
};

/// The buffers of FloorScene::render, kept from frame to frame by the caller: once they have
/// the frame's size, rendering allocates nothing of its own (OpenCV's anti-aliased polygon
/// filling still builds its edge lists on the heap at every call).
struct RenderWork {
  cv::Mat view;                      ///< the floor under the camera, bgr8, the cap drawn on it
  cv::Mat wide;                      ///< view times the gain, CV_16SC3, then plus the noise
  cv::Mat noise;                     ///< CV_16SC3
  std::vector<cv::Point> polygon;    ///< a cap shape in fixed-point view pixels
  std::vector<cv::Point2d> outline;  ///< the button's outline
};

/// Pixels per metre on the floor for a camera at `altitude_m` with horizontal field of view
/// `hfov_deg` and an image `width` pixels wide.
double floor_pixels_per_metre(double altitude_m, double hfov_deg, int width);

class FloorScene {
 public:
  /// Builds the floor texture (tiles, grain, slow shading) and places the distractors (boxes,
  /// cables, triangles, discs, L brackets), all from `settings.seed`.
  explicit FloorScene(const SceneSettings& settings);

  /// The bgr8 view of a camera centred over `centre_m` (sub-pixel), with `cap` drawn when not
  /// null, brightness scaled by `gain` and Gaussian noise of `noise_sigma` gray levels.
  cv::Mat render(cv::Point2d centre_m, cv::Size size, const CapPose* cap, double gain,
                 double noise_sigma, cv::RNG& rng) const;
  /// The same frame into `out` (made bgr8 of `size`; a Mat of that size and type that shares
  /// its block with nothing is written in place), with `work`'s buffers.
  void render(cv::Point2d centre_m, cv::Size size, const CapPose* cap, double gain,
              double noise_sigma, cv::RNG& rng, cv::Mat& out, RenderWork& work) const;

  /// The cap's bounding box in the pixels of a view centred over `centre_m`.
  cv::Rect2f cap_box(cv::Point2d centre_m, cv::Size size, const CapPose& cap) const;
  /// Where world point `p` falls in that view.
  cv::Point2d to_view(cv::Point2d p, cv::Point2d centre_m, cv::Size size) const;

  const std::vector<Distractor>& distractors() const { return distractors_; }
  const SceneSettings& settings() const { return s_; }

 private:
  // Calls f(point) for every point, in world metres, of the cap's crown (shape 0) or visor
  // (shape 1).
  template <class F>
  void cap_shape(const CapPose& cap, int shape, F&& f) const;

  SceneSettings s_;
  cv::Mat texture_;  // bgr8, world_m * pixels_per_metre square
  std::vector<Distractor> distractors_;
};

}  // namespace kestrel::vision
