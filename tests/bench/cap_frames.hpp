// The frames both sides of cap_vs_loop see: the cap circling 0.3 m around the point under a
// hovering camera 1 m up (176x144, 64 degrees), as in graphs/cap_tracker.json.
#pragma once

#include <kestrel/vision/floor_scene.hpp>
#include <vector>

inline std::vector<cv::Mat> render_cap_frames(int n) {
  kestrel::vision::SceneSettings s;
  s.pixels_per_metre = kestrel::vision::floor_pixels_per_metre(1.0, 64.0, 176);
  s.seed = 7;
  kestrel::vision::FloorScene scene(s);
  std::vector<cv::Mat> out;
  cv::RNG rng(7);
  for (int i = 0; i < n; ++i) {
    double a = 0.2 * i / 30.0 / 0.3;
    kestrel::vision::CapPose cap{{0.3 * std::cos(a), -0.3 * std::sin(a)}, a + CV_PI / 2};
    out.push_back(scene.render({0, 0}, {176, 144}, &cap, 1.0, 4.0, rng));
  }
  return out;
}
