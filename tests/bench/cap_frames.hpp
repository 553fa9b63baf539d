// The frames both sides of cap_vs_loop see: the cap circling 0.3 m around the point under a
// hovering camera 1 m up (176x144, 64 degrees), as in graphs/cap_tracker.json.
#pragma once

#include <kestrel/vision/floor_scene.hpp>
#include <vector>

/// Renders those frames one after another, as a camera delivers them: the n-th call of next()
/// gives the n-th frame of render_cap_frames.
class CapFrames {
 public:
  CapFrames() : scene_(settings()), rng_(7) {}
  cv::Mat next() {
    double a = 0.2 * i_++ / 30.0 / 0.3;
    kestrel::vision::CapPose cap{{0.3 * std::cos(a), -0.3 * std::sin(a)}, a + CV_PI / 2};
    cv::Mat out;  // a new frame each time (it is handed on), rendered with kept buffers
    scene_.render({0, 0}, {176, 144}, &cap, 1.0, 4.0, rng_, out, work_);
    return out;
  }

 private:
  static kestrel::vision::SceneSettings settings() {
    kestrel::vision::SceneSettings s;
    s.pixels_per_metre = kestrel::vision::floor_pixels_per_metre(1.0, 64.0, 176);
    s.seed = 7;
    return s;
  }
  kestrel::vision::FloorScene scene_;
  cv::RNG rng_;
  kestrel::vision::RenderWork work_;
  int i_ = 0;
};

inline std::vector<cv::Mat> render_cap_frames(int n) {
  CapFrames frames;
  std::vector<cv::Mat> out;
  for (int i = 0; i < n; ++i) out.push_back(frames.next());
  return out;
}
