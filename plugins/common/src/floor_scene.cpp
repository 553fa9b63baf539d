#include "kestrel/vision/floor_scene.hpp"

#include <algorithm>
#include <cmath>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "kestrel/vision/random.hpp"

namespace kestrel::vision {
namespace {

constexpr double kPi = std::numbers::pi;
constexpr int kShift = 4;  // sub-pixel bits for fillPoly
constexpr double kSub = 1 << kShift;

std::vector<cv::Point> to_fixed(const std::vector<cv::Point2d>& pts) {
  std::vector<cv::Point> out;
  out.reserve(pts.size());
  for (auto& p : pts) out.emplace_back(int(std::lround(p.x * kSub)), int(std::lround(p.y * kSub)));
  return out;
}

std::vector<cv::Point2d> ellipse_points(cv::Point2d c, double a, double b, double rot, double from,
                                        double to, int n) {
  std::vector<cv::Point2d> pts;
  for (int i = 0; i <= n; ++i) {
    double t = from + (to - from) * i / n;
    double x = a * std::cos(t), y = b * std::sin(t);
    pts.emplace_back(c.x + x * std::cos(rot) - y * std::sin(rot),
                     c.y - (x * std::sin(rot) + y * std::cos(rot)));  // screen y is down
  }
  return pts;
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

}  // namespace

double floor_pixels_per_metre(double altitude_m, double hfov_deg, int width) {
  double ground = 2.0 * altitude_m * std::tan(hfov_deg * kPi / 360.0);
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
    double rot = rng.uniform(0, 2 * kPi);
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
          poly.emplace_back(c.x + r * std::cos(rot + k * 2 * kPi / 3),
                            c.y + r * std::sin(rot + k * 2 * kPi / 3));
        }
        radius = r;
        break;
      }
      case 3: {  // disc: a plate, a ball, a lid
        double r = cap * rng.uniform(0.25, 0.75);
        poly = ellipse_points(c, r, r * rng.uniform(0.85, 1.0), rot, 0, 2 * kPi, 40);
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
    std::vector<std::vector<cv::Point>> polys{to_fixed(poly)};
    cv::fillPoly(texture_, polys, color, cv::LINE_AA, kShift);
    distractors_.push_back({c, radius});
  }
}

std::vector<std::vector<cv::Point2d>> FloorScene::cap_shapes(const CapPose& cap) const {
  // Seen from above: the round crown and, in front of it, the visor, a half ellipse reaching
  // 0.7 crown radii beyond the crown, 1.6 radii wide.
  const double r = s_.cap_diameter_m / 2;
  return {ellipse_points(cap.position, r, r, 0, 0, 2 * kPi, 48),
          ellipse_points(cap.position, r * 1.7, r * 0.8, cap.heading, -kPi / 2, kPi / 2, 24)};
}

cv::Point2d FloorScene::to_view(cv::Point2d p, cv::Point2d centre_m, cv::Size size) const {
  return {(p.x - centre_m.x) * s_.pixels_per_metre + size.width / 2.0,
          (p.y - centre_m.y) * s_.pixels_per_metre + size.height / 2.0};
}

cv::Rect2f FloorScene::cap_box(cv::Point2d centre_m, cv::Size size, const CapPose& cap) const {
  double x0 = 1e300, y0 = 1e300, x1 = -1e300, y1 = -1e300;
  for (auto& shape : cap_shapes(cap)) {
    for (auto& p : shape) {
      auto v = to_view(p, centre_m, size);
      x0 = std::min(x0, v.x), y0 = std::min(y0, v.y);
      x1 = std::max(x1, v.x), y1 = std::max(y1, v.y);
    }
  }
  return cv::Rect2f(float(x0), float(y0), float(x1 - x0), float(y1 - y0));
}

cv::Mat FloorScene::render(cv::Point2d centre_m, cv::Size size, const CapPose* cap, double gain,
                           double noise_sigma, cv::RNG& rng) const {
  const double ppm = s_.pixels_per_metre;
  cv::Point2f at(float((centre_m.x + s_.world_m / 2) * ppm - 0.5),
                 float((centre_m.y + s_.world_m / 2) * ppm - 0.5));
  cv::Mat view;
  cv::getRectSubPix(texture_, size, at, view);
  if (cap) {
    std::vector<std::vector<cv::Point>> polys;
    for (auto& shape : cap_shapes(*cap)) {
      for (auto& p : shape) p = to_view(p, centre_m, size);
      polys.push_back(to_fixed(shape));
    }
    for (auto& poly : polys) {  // one by one: their union, not their even-odd difference
      cv::fillPoly(view, std::vector<std::vector<cv::Point>>{poly}, cv::Scalar(40, 34, 30),
                   cv::LINE_AA, kShift);
    }
    // A lighter button on top of the crown, too small to change the silhouette.
    auto c = to_view(cap->position, centre_m, size);
    cv::circle(view, cv::Point(int(c.x * kSub), int(c.y * kSub)), int(0.012 * ppm * kSub),
               cv::Scalar(70, 64, 60), cv::FILLED, cv::LINE_AA, kShift);
  }
  cv::Mat out;
  view.convertTo(out, CV_16S, gain);
  if (noise_sigma > 0) {
    cv::Mat noise(out.size(), out.type());
    rng.fill(noise, cv::RNG::NORMAL, 0, noise_sigma);
    out += noise;
  }
  out.convertTo(out, CV_8U);
  return out;
}

}  // namespace kestrel::vision
