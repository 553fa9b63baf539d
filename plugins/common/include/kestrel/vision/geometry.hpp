// Small geometry shared by the scenes, the proposal nodes and the scorers.
#pragma once

#include <cmath>
#include <numbers>
#include <opencv2/core.hpp>

namespace kestrel::vision {

/// Radians per degree: `angle_deg * kDeg` is in radians.
inline constexpr double kDeg = std::numbers::pi / 180.0;

/// Sub-pixel drawing: OpenCV's drawing functions take fixed-point coordinates with this many
/// fractional bits (their `shift` argument).
inline constexpr int kSubpixelShift = 4;
/// `p` in those fixed-point coordinates.
inline cv::Point subpixel(cv::Point2d p) { return {cvRound(p.x * 16), cvRound(p.y * 16)}; }
/// A length (a radius) in those fixed-point units.
inline int subpixel(double v) { return cvRound(v * 16); }

/// Intersection over union of two boxes; 0 when both are empty.
inline double iou(const cv::Rect2d& a, const cv::Rect2d& b) {
  const double inter = (a & b).area();
  const double uni = a.area() + b.area() - inter;
  return uni > 0 ? inter / uni : 0.0;
}

/// The square of side `side` centred on `centre`, in whole pixels: how a proposal is boxed
/// (hough_circles, moments_filter) and how training patches are cut (synthetic_targets), so
/// that the two agree.
inline cv::Rect square_around(cv::Point2d centre, double side) {
  return {int(std::lround(centre.x - side / 2)), int(std::lround(centre.y - side / 2)),
          int(std::lround(side)), int(std::lround(side))};
}

}  // namespace kestrel::vision
