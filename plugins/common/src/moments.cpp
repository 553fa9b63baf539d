#include <cmath>
#include <kestrel/vision/moments.hpp>
#include <numbers>

namespace kestrel::vision {

cv::Vec3d affine_invariants(const cv::Moments& m) {
  const double m00 = m.m00;
  if (!(m00 > 0)) return {0, 0, 0};
  const double u20 = m.mu20, u02 = m.mu02, u11 = m.mu11;
  const double u30 = m.mu30, u03 = m.mu03, u21 = m.mu21, u12 = m.mu12;
  const double m4 = std::pow(m00, 4), m7 = std::pow(m00, 7), m10 = std::pow(m00, 10);
  const double i1 = (u20 * u02 - u11 * u11) / m4;
  const double i2 = (u30 * u30 * u03 * u03 - 6 * u30 * u21 * u12 * u03 +
                     4 * u30 * u12 * u12 * u12 + 4 * u21 * u21 * u21 * u03 -
                     3 * u21 * u21 * u12 * u12) /
                    m10;
  const double i3 = (u20 * (u21 * u03 - u12 * u12) - u11 * (u30 * u03 - u21 * u12) +
                     u02 * (u30 * u12 - u21 * u21)) /
                    m7;
  return {i1, i2, i3};
}

cv::Vec3d scaled_invariants(const cv::Vec3d& i) {
  const double e = 1.0 / (16 * std::numbers::pi * std::numbers::pi);  // the ellipse's I1
  return {i[0] / e, i[1] / (e * e * e), i[2] / (e * e)};
}

}  // namespace kestrel::vision
