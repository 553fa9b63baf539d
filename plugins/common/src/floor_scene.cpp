#include "kestrel/vision/floor_scene.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "kestrel/vision/geometry.hpp"
#include "kestrel/vision/random.hpp"

namespace kestrel::vision {
namespace {

constexpr double kSub = 1 << kSubpixelShift;

// Calls f with the n + 1 points of an elliptic arc, from angle `from` to `to`.
template <class F>
void for_each_ellipse_point(cv::Point2d c, double a, double b, double rot, double from, double to,
                            int n, F&& f) {
  for (int i = 0; i <= n; ++i) {
    double t = from + (to - from) * i / n;
    double x = a * std::cos(t), y = b * std::sin(t);
    f(cv::Point2d(c.x + x * std::cos(rot) - y * std::sin(rot),
                  c.y - (x * std::sin(rot) + y * std::cos(rot))));  // screen y is down
  }
}

std::vector<cv::Point2d> ellipse_points(cv::Point2d c, double a, double b, double rot, double from,
                                        double to, int n) {
  std::vector<cv::Point2d> pts;
  for_each_ellipse_point(c, a, b, rot, from, to, n, [&](cv::Point2d p) { pts.push_back(p); });
  return pts;
}

cv::Point to_fixed(cv::Point2d p) {
  return {int(std::lround(p.x * kSub)), int(std::lround(p.y * kSub))};
}

// The corners of a w x h rectangle centred on the origin.
std::vector<cv::Point2d> rectangle(double w, double h) {
  std::vector<cv::Point2d> pts;
  for (auto [sx, sy] : {std::pair{-1, -1}, {1, -1}, {1, 1}, {-1, 1}}) {
    pts.emplace_back(sx * w / 2, sy * h / 2);
  }
  return pts;
}

// `pts` turned by `rot` about the origin and moved to `c`.
std::vector<cv::Point2d> placed(cv::Point2d c, double rot, const std::vector<cv::Point2d>& pts) {
  std::vector<cv::Point2d> out;
  for (const auto& p : pts) {
    out.emplace_back(c.x + p.x * std::cos(rot) - p.y * std::sin(rot),
                     c.y + p.x * std::sin(rot) + p.y * std::cos(rot));
  }
  return out;
}

// cv::circle(img, centre, radius, colour, FILLED, LINE_AA, kSubpixelShift), pixel for pixel, with
// the outline in `work` instead of the two lists cv::circle grows at every call: the steps of
// OpenCV's EllipseEx (the outline at 16 fractional bits, then a convex fill).
void fill_circle(cv::Mat& img, cv::Point centre, int radius, const cv::Scalar& colour,
                 RenderWork& work) {
  constexpr int kXyShift = 16;
  constexpr std::int64_t kXyOne = std::int64_t(1) << kXyShift;
  const std::int64_t cx = std::int64_t(centre.x) << (kXyShift - kSubpixelShift);
  const std::int64_t cy = std::int64_t(centre.y) << (kXyShift - kSubpixelShift);
  const std::int64_t r = std::abs(std::int64_t(radius) << (kXyShift - kSubpixelShift));
  int delta = int((r + (kXyOne >> 1)) >> kXyShift);
  delta = delta < 3 ? 90 : delta < 10 ? 30 : delta < 15 ? 18 : 5;
  cv::ellipse2Poly(cv::Point2d(double(cx), double(cy)), cv::Size2d(double(r), double(r)), 0, 0, 360,
                   delta, work.outline);
  work.polygon.clear();
  std::int64_t px = -1, py = -1;  // OpenCV's 0xFFFFFFFFFFFFFFFF
  for (const cv::Point2d& q : work.outline) {
    std::int64_t x = std::int64_t(cvRound(q.x / double(kXyOne))) << kXyShift;
    std::int64_t y = std::int64_t(cvRound(q.y / double(kXyOne))) << kXyShift;
    x += cvRound(q.x - double(x));
    y += cvRound(q.y - double(y));
    if (x != px || y != py) {
      work.polygon.emplace_back(int(x), int(y));
      px = x;
      py = y;
    }
  }
  if (work.polygon.size() == 1) work.polygon.assign(2, cv::Point(int(cx), int(cy)));
  cv::fillConvexPoly(img, work.polygon.data(), int(work.polygon.size()), colour, cv::LINE_AA,
                     kXyShift);
}

}  // namespace

double floor_pixels_per_metre(double altitude_m, double hfov_deg, int width) {
  double ground = 2.0 * altitude_m * std::tan(hfov_deg * std::numbers::pi / 360.0);
  return width / ground;
}

FloorScene::FloorScene(const SceneSettings& settings) : s_(settings) {
  const double ppm = s_.pixels_per_metre;
  const int side = int(std::ceil(s_.world_m * ppm));
  SplitMix64 rng(s_.seed * 0x2545f4914f6cdd1dull + 17);

  // Slow shading: a coarse random grid (one value per 0.5 m) smoothly upsampled.
  int coarse_n = std::max(2, int(s_.world_m / 0.5));
  cv::Mat coarse(coarse_n, coarse_n, CV_32F);
  for (int i = 0; i < coarse.rows; ++i)
    for (int j = 0; j < coarse.cols; ++j) coarse.at<float>(i, j) = float(rng.uniform(-18, 18));
  cv::Mat shade;
  cv::resize(coarse, shade, cv::Size(side, side), 0, 0, cv::INTER_CUBIC);
  // Grain: per-pixel noise blurred over a couple of pixels.
  cv::Mat grain(side, side, CV_32F);
  cv::RNG cvrng(s_.seed);
  cvrng.fill(grain, cv::RNG::NORMAL, 0, 9);
  cv::GaussianBlur(grain, grain, cv::Size(5, 5), 1.2);
  cv::Mat gray = shade + grain + 190.0f;
  // Tiles of 0.4 m with darker grout lines 1 cm wide (still far above the slicing level).
  int tile = std::max(4, int(0.4 * ppm)), grout = std::max(1, int(0.01 * ppm));
  for (int y = 0; y < side; ++y) {
    float* row = gray.ptr<float>(y);
    bool grout_row = y % tile < grout;
    for (int x = 0; x < side; ++x) {
      if (grout_row || x % tile < grout) row[x] -= 35.0f;
    }
  }
  cv::Mat g8;
  gray.convertTo(g8, CV_8U);
  cv::Mat channels[3] = {g8 * 0.92, g8 * 1.0, g8 * 1.04};  // a warm, beige floor
  cv::merge(channels, 3, texture_);

  // Distractors: dark objects the gray-level slice keeps, shaped unlike a cap (and discs,
  // which are like a crown without its visor), sizes overlapping the cap's.
  const double cap = s_.cap_diameter_m;
  const int count = int(std::lround(s_.distractors_per_m2 * s_.world_m * s_.world_m));
  auto to_px = [&](cv::Point2d p) {
    return cv::Point2d((p.x + s_.world_m / 2) * ppm, (p.y + s_.world_m / 2) * ppm);
  };
  for (int i = 0; i < count; ++i) {
    cv::Point2d c(rng.uniform(-s_.world_m / 2, s_.world_m / 2),
                  rng.uniform(-s_.world_m / 2, s_.world_m / 2));
    // Objects lie apart, as things dropped on a floor do: a new one that would touch an
    // earlier one (bounding circles of the largest size, 5 cm clear) is not placed.
    const double reach = 1.25 * cap + 0.05;
    bool clear = std::all_of(distractors_.begin(), distractors_.end(), [&](const Distractor& d) {
      return std::hypot(d.position.x - c.x, d.position.y - c.y) > reach + d.radius_m;
    });
    double rot = rng.uniform(0, 2 * std::numbers::pi);
    int level = int(rng.uniform(15, 75));
    cv::Scalar color(level * 0.9, level, level * 1.1);
    std::vector<cv::Point2d> poly;
    double radius = 0;
    switch (rng.below(5)) {
      case 0: {  // box or book
        double w = cap * rng.uniform(0.4, 1.5), h = cap * rng.uniform(0.3, 1.2);
        poly = placed(c, rot, rectangle(w, h));
        radius = std::hypot(w, h) / 2;
        break;
      }
      case 1: {  // cable or stick
        double l = cap * rng.uniform(1.0, 2.5), w = cap * rng.uniform(0.06, 0.15);
        poly = placed(c, rot, rectangle(l, w));
        radius = l / 2;
        break;
      }
      case 2: {  // triangle
        double r = cap * rng.uniform(0.35, 0.8);
        for (int k = 0; k < 3; ++k) {
          poly.emplace_back(c.x + r * std::cos(rot + k * 2 * std::numbers::pi / 3),
                            c.y + r * std::sin(rot + k * 2 * std::numbers::pi / 3));
        }
        radius = r;
        break;
      }
      case 3: {  // disc: a plate, a ball, a lid
        double r = cap * rng.uniform(0.25, 0.75);
        poly = ellipse_points(c, r, r * rng.uniform(0.85, 1.0), rot, 0, 2 * std::numbers::pi, 40);
        radius = r;
        break;
      }
      default: {  // L bracket
        double l = cap * rng.uniform(0.6, 1.2), w = cap * rng.uniform(0.15, 0.3);
        std::vector<cv::Point2d> pts;
        for (auto [x0, y0] : {std::pair{0.0, 0.0}, {l, 0.0}, {l, w}, {w, w}, {w, l}, {0.0, l}}) {
          pts.emplace_back(x0 - l / 3, y0 - l / 3);
        }
        poly = placed(c, rot, pts);
        radius = l;
        break;
      }
    }
    if (!clear || radius > reach) continue;
    for (auto& p : poly) p = to_px(p);
    std::vector<std::vector<cv::Point>> polys(1);
    for (auto& p : poly) polys[0].push_back(to_fixed(p));
    cv::fillPoly(texture_, polys, color, cv::LINE_AA, kSubpixelShift);
    distractors_.push_back({c, radius});
  }
}

template <class F>
void FloorScene::cap_shape(const CapPose& cap, int shape, F&& f) const {
  // Seen from above: the round crown and, in front of it, the visor, a half ellipse reaching
  // 0.7 crown radii beyond the crown, 1.6 radii wide.
  const double r = s_.cap_diameter_m / 2;
  if (shape == 0) {
    for_each_ellipse_point(cap.position, r, r, 0, 0, 2 * std::numbers::pi, 48, f);
  } else {
    for_each_ellipse_point(cap.position, r * 1.7, r * 0.8, cap.heading, -std::numbers::pi / 2,
                           std::numbers::pi / 2, 24, f);
  }
}

cv::Point2d FloorScene::to_view(cv::Point2d p, cv::Point2d centre_m, cv::Size size) const {
  return {(p.x - centre_m.x) * s_.pixels_per_metre + size.width / 2.0,
          (p.y - centre_m.y) * s_.pixels_per_metre + size.height / 2.0};
}

cv::Rect2f FloorScene::cap_box(cv::Point2d centre_m, cv::Size size, const CapPose& cap) const {
  double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;
  for (int shape = 0; shape < 2; ++shape) {
    cap_shape(cap, shape, [&](cv::Point2d p) {
      auto v = to_view(p, centre_m, size);
      x0 = std::min(x0, v.x), y0 = std::min(y0, v.y);
      x1 = std::max(x1, v.x), y1 = std::max(y1, v.y);
    });
  }
  return cv::Rect2f(float(x0), float(y0), float(x1 - x0), float(y1 - y0));
}

cv::Mat FloorScene::render(cv::Point2d centre_m, cv::Size size, const CapPose* cap, double gain,
                           double noise_sigma, cv::RNG& rng) const {
  RenderWork work;
  cv::Mat out;
  render(centre_m, size, cap, gain, noise_sigma, rng, out, work);
  return out;
}

void FloorScene::render(cv::Point2d centre_m, cv::Size size, const CapPose* cap, double gain,
                        double noise_sigma, cv::RNG& rng, cv::Mat& out, RenderWork& work) const {
  const double ppm = s_.pixels_per_metre;
  cv::Point2f at(float((centre_m.x + s_.world_m / 2) * ppm - 0.5),
                 float((centre_m.y + s_.world_m / 2) * ppm - 0.5));
  cv::Mat& view = work.view;
  cv::getRectSubPix(texture_, size, at, view);
  if (cap) {
    // One by one: their union, not their even-odd difference.
    for (int shape = 0; shape < 2; ++shape) {
      work.polygon.clear();
      cap_shape(*cap, shape, [&](cv::Point2d p) {
        work.polygon.push_back(to_fixed(to_view(p, centre_m, size)));
      });
      const cv::Point* points = work.polygon.data();
      const int count = int(work.polygon.size());
      cv::fillPoly(view, &points, &count, 1, cv::Scalar(40, 34, 30), cv::LINE_AA, kSubpixelShift);
    }
    // A lighter button on top of the crown, too small to change the silhouette.
    auto c = to_view(cap->position, centre_m, size);
    fill_circle(view, cv::Point(int(c.x * kSub), int(c.y * kSub)), int(0.012 * ppm * kSub),
                cv::Scalar(70, 64, 60), work);
  }
  view.convertTo(work.wide, CV_16S, gain);
  if (noise_sigma > 0) {
    work.noise.create(size, CV_16SC3);
    // In runs of 90 pixels: RNG::fill keeps the normal samples of up to 90 pixels of 3
    // channels in its stack buffer and takes a heap block for more. The samples come from the
    // generator one after another either way, so the noise is the same.
    cv::Mat flat = work.noise.reshape(3, 1);
    for (int x = 0; x < flat.cols; x += 90) {
      cv::Mat run = flat.colRange(x, std::min(flat.cols, x + 90));
      rng.fill(run, cv::RNG::NORMAL, 0, noise_sigma);
    }
    work.wide += work.noise;
  }
  work.wide.convertTo(out, CV_8U);
}

}  // namespace kestrel::vision
