#include "kestrel/vision/grid.hpp"

#include <cmath>
#include <stdexcept>
#include <string>

namespace kestrel::vision {

std::vector<GridWindow> grid_layout(cv::Size frame, int window, int levels) {
  if (window <= 0 || window > frame.width || window > frame.height || levels < 0) {
    throw std::invalid_argument("a " + std::to_string(window) + "x" + std::to_string(window) +
                                " window with " + std::to_string(levels) +
                                " levels does not fit a " + std::to_string(frame.width) + "x" +
                                std::to_string(frame.height) + " frame");
  }
  const double sqrt3_2 = std::sqrt(3.0) / 2.0;
  const double cx = (frame.width - window) / 2.0, cy = (frame.height - window) / 2.0;
  const double ux = levels ? cx / levels : 0, uy = levels ? cy / (levels * sqrt3_2) : 0;
  // Hexagon corners in lattice units, counter-clockwise on screen (y down) from +x.
  const double corner[6][2] = {{1, 0},  {0.5, -sqrt3_2}, {-0.5, -sqrt3_2},
                               {-1, 0}, {-0.5, sqrt3_2}, {0.5, sqrt3_2}};
  std::vector<GridWindow> out;
  out.push_back({cv::Rect(int(std::lround(cx)), int(std::lround(cy)), window, window), 0});
  for (int n = 1; n <= levels; ++n) {
    for (int side = 0; side < 6; ++side) {
      const double* a = corner[side];
      const double* b = corner[(side + 1) % 6];
      for (int step = 0; step < n; ++step) {
        double t = double(step) / n;
        double x = n * (a[0] + t * (b[0] - a[0])), y = n * (a[1] + t * (b[1] - a[1]));
        int left = int(std::lround(cx + x * ux)), top = int(std::lround(cy + y * uy));
        out.push_back({cv::Rect(left, top, window, window), n});
      }
    }
  }
  return out;
}

}  // namespace kestrel::vision
