#include "kestrel/vision/ccd.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <opencv2/imgproc.hpp>

namespace kestrel::vision {

std::optional<Blob> main_blob(const cv::Mat& mask, std::optional<cv::Point2f> at) {
  CV_Assert(mask.type() == CV_8UC1);
  std::vector<std::vector<cv::Point>> contours;
  cv::findContours(mask, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
  std::optional<Blob> best;
  bool best_holds = false;
  for (auto& c : contours) {
    // A one-pixel-wide region has zero contour area; count its pixels so it still competes.
    double area = std::max(cv::contourArea(c), double(c.size()) * 0.5);
    bool holds = at && cv::pointPolygonTest(c, *at, false) >= 0;
    if (!best || holds > best_holds || (holds == best_holds && area > best->area)) {
      best = Blob{std::move(c), {}, area};
      best_holds = holds;
    }
  }
  if (best) best->box = cv::boundingRect(best->contour);
  return best;
}

std::optional<Blob> ccd(const cv::Mat& mask, cv::Point2f fixed, int bins, CcdNorm norm, float* out,
                        bool from_centroid, bool align_max) {
  std::fill(out, out + bins, 0.0f);
  std::optional<Blob> blob = main_blob(mask, fixed);
  if (!blob) return blob;
  if (from_centroid) {
    cv::Moments m = cv::moments(blob->contour);
    if (m.m00 > 0) fixed = cv::Point2f(float(m.m10 / m.m00), float(m.m01 / m.m00));
  }

  const double per_rad = bins / (2.0 * std::numbers::pi);
  auto polar = [&](cv::Point p, double& u, double& r) {
    double dx = p.x - fixed.x, dy = fixed.y - p.y;  // y up, so angles run counter-clockwise
    r = std::hypot(dx, dy);
    u = std::atan2(dy, dx) * per_rad;  // in bins, (-bins/2, bins/2]
  };
  auto put = [&](long k, double r) {
    long b = ((k % bins) + bins) % bins;
    out[b] = std::max(out[b], float(r));
  };
  const auto& c = blob->contour;
  double u0, r0;
  polar(c[0], u0, r0);
  put(std::lround(u0), r0);
  for (std::size_t i = 0; i < c.size(); ++i) {
    double u1, r1;
    polar(c[(i + 1) % c.size()], u1, r1);
    // The short way round between two neighbouring pixels (they are at most one pixel apart,
    // so the segment never sweeps more than half a turn unless it passes through `fixed`).
    double du = u1 - u0;
    if (du > bins / 2.0) du -= bins;
    if (du < -bins / 2.0) du += bins;
    double lo = std::min(u0, u0 + du), hi = std::max(u0, u0 + du);
    for (long k = long(std::ceil(lo)); k <= long(std::floor(hi)); ++k) {
      double t = du == 0 ? 0 : (k - u0) / du;
      put(k, r0 + t * (r1 - r0));
    }
    put(std::lround(u1), r1);
    u0 = u1;
    r0 = r1;
  }

  if (align_max) std::rotate(out, std::max_element(out, out + bins), out + bins);
  double scale = 1.0;
  if (norm == CcdNorm::kMax) {
    scale = *std::max_element(out, out + bins);
  } else if (norm == CcdNorm::kWindow) {
    double w = mask.cols - 1, h = mask.rows - 1, fx = fixed.x, fy = fixed.y;
    scale = std::max({std::hypot(fx, fy), std::hypot(w - fx, fy), std::hypot(fx, h - fy),
                      std::hypot(w - fx, h - fy)});
  }
  if (scale > 0 && scale != 1.0) {
    for (int k = 0; k < bins; ++k) out[k] = float(out[k] / scale);
  }
  return blob;
}

}  // namespace kestrel::vision
