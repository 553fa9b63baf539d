// The "grid check" window layout (AR.Drone paper, Section 2 and Figure 12).
#pragma once

#include <opencv2/core.hpp>
#include <vector>

namespace kestrel::vision {

/// One window of the grid check.
struct GridWindow {
  cv::Rect box;
  int level = 0;  ///< 0: the centre; level n: the n-th ring outward
};

/// Windows of `window` x `window` pixels over a frame of `frame`, in check order: the centre
/// first, then ring by ring outward.
///
/// The centres lie on a hexagonal lattice around the frame centre: level n is the ring of 6n
/// lattice points at hexagonal distance n, so levels 0..2 give 1 + 6 + 12 = 19 windows, the
/// paper's count. The lattice is stretched so the outermost ring touches the frame edges:
/// unit x = (W - window) / 2 / levels, unit y = (H - window) / 2 / (levels * sqrt(3) / 2).
/// Within a ring, windows run counter-clockwise (on screen) from the rightmost one.
/// For 176 x 144 and 70 x 70, levels 2 (centres relative to the frame centre, pixels):
///   level 0: (0, 0)
///   level 1: (26.5, 0) (13.3, -18.5) (-13.3, -18.5) (-26.5, 0) (-13.3, 18.5) (13.3, 18.5)
///   level 2: (53, 0) (39.8, -18.5) (26.5, -37) (0, -37) (-26.5, -37) (-39.8, -18.5)
///            (-53, 0) (-39.8, 18.5) (-26.5, 37) (0, 37) (26.5, 37) (39.8, 18.5)
/// Throws std::invalid_argument when the window does not fit the frame.
std::vector<GridWindow> grid_layout(cv::Size frame, int window, int levels);

}  // namespace kestrel::vision
