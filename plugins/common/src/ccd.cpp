#include "kestrel/vision/ccd.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <opencv2/imgproc.hpp>

namespace kestrel::vision {
namespace {

// Marks of traced border pixels, as cv::findContours leaves them in its copy of the image:
// a pixel whose right neighbour lies outside the region, and any other border pixel.
constexpr signed char kRightEdge = static_cast<signed char>(2 | -128);
constexpr signed char kBorder = 2;

// Follows the outer border that starts at *i0 (an unvisited pixel whose left neighbour is
// 0), at mask point `pt`, and appends every pixel of it: OpenCV's icvFetchContour for an
// outer border and CHAIN_APPROX_NONE, step for step, so the points come out identical.
void follow_border(signed char* i0, int step, cv::Point pt, std::vector<cv::Point>& out) {
  // The 8 neighbours counter-clockwise from the right (y down), twice, so a search can run
  // past the eighth without wrapping.
  const int deltas[16] = {1, -step + 1, -step, -step - 1, -1, step - 1, step, step + 1,
                          1, -step + 1, -step, -step - 1, -1, step - 1, step, step + 1};
  static constexpr int kCode[8][2] = {{1, 0},  {1, -1}, {0, -1}, {-1, -1},
                                      {-1, 0}, {-1, 1}, {0, 1},  {1, 1}};
  int s = 4, s_end = 4;
  signed char* i1;
  do {
    s = (s - 1) & 7;
    i1 = i0 + deltas[s];
  } while (*i1 == 0 && s != s_end);
  if (s == s_end) {  // a single pixel
    *i0 = kRightEdge;
    out.push_back(pt);
    return;
  }
  signed char *i3 = i0, *i4 = i0;
  for (;;) {
    s_end = s;
    while (s < 15) {
      i4 = i3 + deltas[++s];
      if (*i4 != 0) break;
    }
    s &= 7;
    if (unsigned(s - 1) < unsigned(s_end)) {
      *i3 = kRightEdge;
    } else if (*i3 == 1) {
      *i3 = kBorder;
    }
    out.push_back(pt);
    pt.x += kCode[s][0];
    pt.y += kCode[s][1];
    if (i4 == i0 && i3 == i1) break;
    i3 = i4;
    s = (s + 4) & 7;
  }
}

}  // namespace

void external_contours(const cv::Mat& mask, BlobWork& work) {
  CV_Assert(mask.type() == CV_8UC1);
  // A 0 / 1 copy inside a zero border, as findContours makes (copyMakeBorder, then a
  // threshold), into the same buffer every call.
  const int rows = mask.rows + 2, cols = mask.cols + 2;
  work.padded.create(rows, cols, CV_8SC1);
  std::fill_n(work.padded.ptr<signed char>(0), cols, 0);
  std::fill_n(work.padded.ptr<signed char>(rows - 1), cols, 0);
  for (int y = 0; y < mask.rows; ++y) {
    const unsigned char* src = mask.ptr<unsigned char>(y);
    signed char* dst = work.padded.ptr<signed char>(y + 1);
    dst[0] = dst[cols - 1] = 0;
    for (int x = 0; x < mask.cols; ++x) dst[x + 1] = src[x] != 0;
  }
  work.points.clear();
  work.contours.clear();
  // Room for the contours of all but the most tangled masks up front, so that a stream of
  // masks seldom grows the buffers after its first: one point per pixel, 64 regions.
  work.points.reserve(mask.total());
  work.contours.reserve(64);

  // OpenCV's raster scan in RETR_EXTERNAL mode (cvFindNextContour, mode 0): an unvisited
  // pixel after a 0 starts an outer border unless the last border met on the row marks the
  // inside of another region (a region in a hole); hole borders are not followed.
  const int step = int(work.padded.step);
  for (int y = 1; y < rows - 1; ++y) {
    signed char* row = work.padded.ptr<signed char>(y);
    int prev = 0, last_border = 0;  // last_border: findContours' lnbd.x on this row
    for (int x = 1; x < cols - 1; ++x) {
      const int p = row[x];
      if (p == prev) continue;
      if (prev == 0 && p == 1 && row[last_border] <= 0) {
        last_border = x;
        const int begin = int(work.points.size());
        follow_border(row + x, step, cv::Point(x - 1, y - 1), work.points);
        work.contours.emplace_back(begin, int(work.points.size()));
        prev = row[x];  // the scan goes on from the pixel as the border marked it
        continue;
      }
      if (prev >= 1 && p == 0 && (prev & -2)) last_border = x - 1;  // a hole's start
      prev = p;
      if (prev & -2) last_border = x;
    }
  }
  // findContours lists the outer contours last found first.
  std::reverse(work.contours.begin(), work.contours.end());
}

const Blob* main_blob(const cv::Mat& mask, std::optional<cv::Point2f> at, BlobWork& work) {
  external_contours(mask, work);
  int best = -1;
  bool best_holds = false;
  double best_area = 0;
  for (int i = 0; i < int(work.contours.size()); ++i) {
    auto [begin, end] = work.contours[std::size_t(i)];
    const cv::Mat c(end - begin, 1, CV_32SC2, work.points.data() + begin);
    // A one-pixel-wide region has zero contour area; count its pixels so it still competes.
    double area = std::max(cv::contourArea(c), double(end - begin) * 0.5);
    bool holds = at && cv::pointPolygonTest(c, *at, false) >= 0;
    if (best < 0 || holds > best_holds || (holds == best_holds && area > best_area)) {
      best = i;
      best_holds = holds;
      best_area = area;
    }
  }
  if (best < 0) return nullptr;
  auto [begin, end] = work.contours[std::size_t(best)];
  work.blob.contour.reserve(mask.total());  // as the points: grown once, not blob by blob
  work.blob.contour.assign(work.points.begin() + begin, work.points.begin() + end);
  work.blob.area = best_area;
  work.blob.box = cv::boundingRect(work.blob.contour);
  return &work.blob;
}

std::optional<Blob> main_blob(const cv::Mat& mask, std::optional<cv::Point2f> at) {
  BlobWork work;
  if (!main_blob(mask, at, work)) return std::nullopt;
  return std::move(work.blob);
}

const Blob* ccd(const cv::Mat& mask, cv::Point2f fixed, int bins, CcdNorm norm, float* out,
                BlobWork& work, bool from_centroid, bool align_max) {
  std::fill(out, out + bins, 0.0f);
  const Blob* blob = main_blob(mask, fixed, work);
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

std::optional<Blob> ccd(const cv::Mat& mask, cv::Point2f fixed, int bins, CcdNorm norm, float* out,
                        bool from_centroid, bool align_max) {
  BlobWork work;
  if (!ccd(mask, fixed, bins, norm, out, work, from_centroid, align_max)) return std::nullopt;
  return std::move(work.blob);
}

}  // namespace kestrel::vision
