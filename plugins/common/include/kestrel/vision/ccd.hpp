// Centroid-contour distance (AR.Drone paper, Section 2 and Figure 3).
#pragma once

#include <opencv2/core.hpp>
#include <optional>
#include <utility>
#include <vector>

namespace kestrel::vision {

/// One 8-connected white region of a binary mask.
struct Blob {
  std::vector<cv::Point> contour;  ///< outer contour, every pixel (no approximation)
  cv::Rect box;                    ///< bounding box in mask pixels
  double area = 0;                 ///< contour area in pixels
};

/// The buffers of external_contours, main_blob and ccd, kept from call to call by the caller
/// (a node keeps one in Context::scratch): once they have grown to a stream's masks, the
/// calls allocate nothing.
struct BlobWork {
  cv::Mat padded;                             ///< the mask, 0 / 1, inside a zero border
  std::vector<cv::Point> points;              ///< every contour's points, one after another
  std::vector<std::pair<int, int>> contours;  ///< [begin, end) of each contour in `points`
  Blob blob;                                  ///< main_blob's answer
};

/// The outer contours of the 8-connected regions of the mono8 `mask` (any non-zero pixel is
/// white), into work.points and work.contours: the same contours, each from the same pixel in
/// the same direction, in the same order as cv::findContours(RETR_EXTERNAL,
/// CHAIN_APPROX_NONE) gives them (Suzuki and Abe's border following), without its
/// allocations.
void external_contours(const cv::Mat& mask, BlobWork& work);

/// The main blob of the mono8 `mask`: the one whose outer contour holds the point `at` (when
/// given and one does), else the one of largest contour area (the first of equals, in
/// external_contours' order); none when the mask is all zero.
std::optional<Blob> main_blob(const cv::Mat& mask, std::optional<cv::Point2f> at = {});
/// The same in `work`: returns &work.blob, or null when the mask is all zero.
const Blob* main_blob(const cv::Mat& mask, std::optional<cv::Point2f> at, BlobWork& work);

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
/// The same in `work`, allocating nothing once its buffers have grown: returns &work.blob, or
/// null when the mask is all zero.
const Blob* ccd(const cv::Mat& mask, cv::Point2f fixed, int bins, CcdNorm norm, float* out,
                BlobWork& work, bool from_centroid = false, bool align_max = false);

}  // namespace kestrel::vision
