// Centroid-contour distance (AR.Drone paper, Section 2 and Figure 3).
#pragma once

#include <opencv2/core.hpp>
#include <optional>
#include <vector>

namespace kestrel::vision {

/// One 8-connected white region of a binary mask.
struct Blob {
  std::vector<cv::Point> contour;  ///< outer contour, every pixel (no approximation)
  cv::Rect box;                    ///< bounding box in mask pixels
  double area = 0;                 ///< contour area in pixels
};

/// The main blob of the mono8 `mask`: the one whose outer contour holds the point `at` (when
/// given and one does), else the one of largest contour area; none when the mask is all zero.
std::optional<Blob> main_blob(const cv::Mat& mask, std::optional<cv::Point2f> at = {});

enum class CcdNorm {
  kNone,    ///< distances in pixels
  kMax,     ///< divided by the largest distance: scale-free shape, size lost
  kWindow,  ///< divided by the distance from the fixed point to the farthest mask corner
};

/// Centroid-contour distance of the main blob of `mask` (the one holding `fixed`, else the
/// largest): for each of `bins` directions
/// (bin k at k * 360 / bins degrees, counter-clockwise from the +x axis with y pointing up
/// on screen), the distance from `fixed` to the farthest contour point in that direction.
/// Consecutive contour pixels are joined by straight segments, so every direction the
/// contour sweeps gets a value even when the blob is small; a direction the contour never
/// crosses (the fixed point outside the blob, looking away) gets 0, as does every direction
/// of an empty mask. Writes `bins` floats to `out` and returns the blob (none when empty).
/// Options beyond the paper's: with `from_centroid`, distances are measured from the main
/// blob's centroid (the blob is still the one holding `fixed`), so the features no longer
/// move with the blob; with `align_max`, the bins are rotated so the farthest direction comes
/// first, so they no longer turn with it either.
std::optional<Blob> ccd(const cv::Mat& mask, cv::Point2f fixed, int bins, CcdNorm norm, float* out,
                        bool from_centroid = false, bool align_max = false);

}  // namespace kestrel::vision
