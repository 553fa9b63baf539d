#include <algorithm>
#include <cmath>
#include <kestrel/vision/geometry.hpp>
#include <kestrel/vision/random.hpp>
#include <kestrel/vision/target_scene.hpp>
#include <numbers>
#include <opencv2/imgproc.hpp>

namespace kestrel::vision {

namespace {

// Purposes of the independent random streams (random.hpp's stream_seed).
enum Purpose : std::uint64_t { kTexture = 1, kFrame = 2, kPatch = 3, kShape = 4, kNoise = 5 };

constexpr int kTextureMargin = 64;

double radians(double deg) { return deg * std::numbers::pi / 180; }

}  // namespace

const char* shape_name(TargetShape shape) {
  static const char* const names[kShapes] = {"ring",   "bullseye", "disc",   "crossed",
                                             "pacman", "landolt",  "square", "text"};
  return names[int(shape)];
}

TargetScene::TargetScene(const TargetSceneSettings& settings) : s_(settings) {
  // Ground: octaves of smooth noise (blotches of a few tens of pixels down to grain), fixed
  // per seed; each frame takes it at another offset.
  const cv::Size size(std::max(512, s_.size.width + 2 * kTextureMargin),
                      std::max(512, s_.size.height + 2 * kTextureMargin));
  texture_ = cv::Mat::zeros(size, CV_32F);
  SplitMix64 r(stream_seed(s_.seed, 0, kTexture));
  const struct {
    int cell;
    double amplitude;
  } octaves[] = {{48, 18}, {12, 7}, {3, 3}};
  cv::Mat small, big;
  for (const auto& o : octaves) {
    small.create((size.height + o.cell - 1) / o.cell + 1, (size.width + o.cell - 1) / o.cell + 1,
                 CV_32F);
    for (int y = 0; y < small.rows; ++y) {
      for (int x = 0; x < small.cols; ++x) small.at<float>(y, x) = float(r.uniform(-1, 1));
    }
    cv::resize(small, big, cv::Size(small.cols * o.cell, small.rows * o.cell), 0, 0,
               cv::INTER_CUBIC);
    texture_ += big(cv::Rect(cv::Point(), size)) * o.amplitude;
  }
  // Sensor noise: one unit-normal field, taken at a random offset per frame (drawing 300 000
  // normal numbers a frame would cost more than the rest of the frame).
  noise_.create(size, CV_32F);
  cv::RNG rng(stream_seed(s_.seed, 0, kNoise));
  rng.fill(noise_, cv::RNG::NORMAL, 0.0, 1.0);
}

void TargetScene::add_noise(SplitMix64& r, cv::Mat& canvas) {
  const cv::Point at(int(r.below(std::uint64_t(noise_.cols - canvas.cols + 1))),
                     int(r.below(std::uint64_t(noise_.rows - canvas.rows + 1))));
  cv::scaleAdd(noise_(cv::Rect(at, canvas.size())), s_.noise_sigma, canvas, canvas);
}

void TargetScene::ground(std::uint64_t seed, cv::Size size, cv::Mat& out) {
  SplitMix64 r(seed);
  const cv::Point at(int(r.below(std::uint64_t(texture_.cols - size.width + 1))),
                     int(r.below(std::uint64_t(texture_.rows - size.height + 1))));
  const double base = r.uniform(110, 170);
  out.create(size, CV_32F);
  texture_(cv::Rect(at, size)).convertTo(out, CV_32F, 1.0, base);
  // Lighting: a linear gradient of `lighting` of the base level across the frame.
  const double dir = r.uniform(0, 2 * std::numbers::pi);
  const double gx = std::cos(dir) * s_.lighting * base / std::max(1, size.width);
  const double gy = std::sin(dir) * s_.lighting * base / std::max(1, size.height);
  const float step = float(gx);
  for (int y = 0; y < size.height; ++y) {
    float* p = out.ptr<float>(y);
    const float row = float(gy * (y - size.height / 2.0) - gx * size.width / 2.0);
    for (int x = 0; x < size.width; ++x) p[x] += row + step * float(x);  // vectorised
  }
  // Clutter: faint strokes and blobs, what an edge detector fires on besides the objects.
  const int n = s_.clutter > 0 ? int(r.below(std::uint64_t(s_.clutter) + 1)) : 0;
  for (int i = 0; i < n; ++i) {
    const cv::Point a(int(r.uniform(0, size.width)), int(r.uniform(0, size.height)));
    const double level = base + r.uniform(-30, 30);
    if (r.uniform() < 0.5) {
      const cv::Point b(a.x + int(r.uniform(-80, 80)), a.y + int(r.uniform(-80, 80)));
      cv::line(out, a, b, level, int(r.uniform(1, 4)), cv::LINE_8);
    } else {
      const cv::Size axes(int(r.uniform(4, 30)), int(r.uniform(4, 30)));
      cv::ellipse(out, a, axes, r.uniform(0, 180), 0, 360, level, -1, cv::LINE_8);
    }
  }
}

// The shape is drawn upright at its radius on a canvas of its own (255 on 0, anti-aliased),
// then mapped into the frame by the object's rotation and tilt: an affine map, so the shape's
// affine moment invariants are those of the upright one (thesis §2.4's AMIs).
cv::Rect2f TargetScene::draw(const TargetObject& o, std::uint64_t seed, cv::Mat& gray) {
  SplitMix64 r(seed);
  const double R = o.radius;
  const int side = 2 * int(std::ceil(R * 1.5)) + 6;
  const cv::Point2d c(side / 2.0, side / 2.0);
  shape_ = cv::Mat::zeros(side, side, CV_8U);
  // Sub-pixel drawing (geometry.hpp).
  constexpr int kShift = kSubpixelShift;
  auto fx = [](cv::Point2d p) { return subpixel(p); };
  auto fr = [](double v) { return subpixel(v); };
  auto disc = [&](double radius, int value) {
    cv::circle(shape_, fx(c), fr(radius), value, -1, cv::LINE_AA, kShift);
  };
  auto bar = [&](double angle_deg, double from, double to, double half_width, int value) {
    const double a = radians(angle_deg);
    const cv::Point2d d(std::cos(a), std::sin(a)), n(-d.y, d.x);
    const cv::Point2d p0 = c + d * from, p1 = c + d * to;
    const cv::Point pts[4] = {fx(p0 + n * half_width), fx(p1 + n * half_width),
                              fx(p1 - n * half_width), fx(p0 - n * half_width)};
    cv::fillConvexPoly(shape_, pts, 4, value, cv::LINE_AA, kShift);
  };
  switch (o.shape) {
    case TargetShape::kRing:
      disc(R, 255);
      disc(R * r.uniform(0.45, 0.65), 0);
      break;
    case TargetShape::kBullseye:
      disc(R, 255);
      disc(R * 0.68, 0);
      disc(R * 0.36, 255);
      break;
    case TargetShape::kDisc:
      disc(R, 255);
      break;
    case TargetShape::kCrossed:
      disc(R, 255);
      disc(R * 0.72, 0);
      bar(r.uniform(0, 180), -R * 0.9, R * 0.9, R * 0.14, 255);
      break;
    case TargetShape::kPacman: {
      disc(R, 255);
      const double w = r.uniform(55, 100);
      cv::ellipse(shape_, fx(c), cv::Size(fr(R + 2), fr(R + 2)), 0, -w / 2, w / 2, 0, -1,
                  cv::LINE_AA, kShift);
      break;
    }
    case TargetShape::kLandolt:
      disc(R, 255);
      disc(R * 0.55, 0);
      bar(0, 0, R + 2, R * 0.2, 0);
      break;
    case TargetShape::kSquare: {
      const double h = R * 0.85;
      const cv::Point pts[4] = {fx(c + cv::Point2d(-h, -h)), fx(c + cv::Point2d(h, -h)),
                                fx(c + cv::Point2d(h, h)), fx(c + cv::Point2d(-h, h))};
      cv::fillConvexPoly(shape_, pts, 4, 255, cv::LINE_AA, kShift);
      if (r.uniform() < 0.5) {
        const double i = h * 0.6;
        const cv::Point in[4] = {fx(c + cv::Point2d(-i, -i)), fx(c + cv::Point2d(i, -i)),
                                 fx(c + cv::Point2d(i, i)), fx(c + cv::Point2d(-i, i))};
        cv::fillConvexPoly(shape_, in, 4, 0, cv::LINE_AA, kShift);
      }
      break;
    }
    case TargetShape::kText: {
      std::string text;
      for (int i = 1 + int(r.below(3)); i > 0; --i) text += char('A' + r.below(26));
      const int thickness = std::max(2, int(R / 5));
      int base = 0;
      const cv::Size unit = cv::getTextSize(text, cv::FONT_HERSHEY_DUPLEX, 1.0, thickness, &base);
      const double scale = 1.8 * R / std::max(1, std::max(unit.width, unit.height));
      const cv::Size t = cv::getTextSize(text, cv::FONT_HERSHEY_DUPLEX, scale, thickness, &base);
      cv::putText(shape_, text, cv::Point(int(c.x - t.width / 2.0), int(c.y + t.height / 2.0)),
                  cv::FONT_HERSHEY_DUPLEX, scale, 255, thickness, cv::LINE_AA);
      break;
    }
  }
  // Canvas -> frame: p = centre + Rot(angle) diag(1, aspect) (q - c).
  const double a = radians(o.angle), ca = std::cos(a), sa = std::sin(a);
  cv::Matx23d m(ca, -sa * o.aspect, 0, sa, ca * o.aspect, 0);
  m(0, 2) = o.center.x - (m(0, 0) * c.x + m(0, 1) * c.y);
  m(1, 2) = o.center.y - (m(1, 0) * c.x + m(1, 1) * c.y);
  const double reach = side * 0.75;
  const cv::Rect area = cv::Rect(cv::Point(int(o.center.x - reach), int(o.center.y - reach)),
                                 cv::Size(int(2 * reach) + 1, int(2 * reach) + 1)) &
                        cv::Rect(cv::Point(), gray.size());
  if (area.empty()) return {};
  m(0, 2) -= area.x;
  m(1, 2) -= area.y;
  cv::warpAffine(shape_, warped_, m, area.size(), cv::INTER_LINEAR, cv::BORDER_CONSTANT, 0);
  // The object's level: the ground's under it, darker (two in three) or lighter by a contrast
  // a camera sees a printed target with.
  const double under = cv::mean(gray(area), warped_ > 0)[0];
  const double contrast = r.uniform(55, 110) * (r.uniform() < 0.65 ? -1 : 1);
  const float level = float(std::clamp(under + contrast, 10.0, 245.0));
  for (int y = 0; y < area.height; ++y) {
    const std::uint8_t* w = warped_.ptr<std::uint8_t>(y);
    float* g = gray.ptr<float>(area.y + y) + area.x;
    for (int x = 0; x < area.width; ++x) {
      if (w[x]) {
        const float alpha = w[x] * (1.0f / 255);
        g[x] += (level - g[x]) * alpha;
      }
    }
  }
  cv::Rect2f box(cv::boundingRect(warped_));
  box.x += float(area.x);
  box.y += float(area.y);
  return box;
}

void TargetScene::frame(std::uint64_t index, bool bgr, TargetFrame& out) {
  SplitMix64 r(stream_seed(s_.seed, index, kFrame));
  ground(r.next(), s_.size, canvas_);
  out.objects.clear();
  auto count = [&](int lo, int hi) { return lo + int(r.below(std::uint64_t(hi - lo + 1))); };
  const int targets = count(s_.targets_min, s_.targets_max);
  const int decoys = count(s_.decoys_min, s_.decoys_max);
  for (int i = 0; i < targets + decoys; ++i) {
    TargetObject o;
    o.shape = i < targets ? TargetShape(r.below(kTargetShapes))
                          : TargetShape(kTargetShapes + int(r.below(kShapes - kTargetShapes)));
    o.aspect = float(std::cos(radians(r.uniform(0, s_.tilt_max_deg))));
    o.angle = float(r.uniform(0, 180));
    // Placed whole inside the frame and apart from the others; a crowded frame draws fewer.
    bool placed = false;
    for (int attempt = 0; attempt < 40 && !placed; ++attempt) {
      o.radius = float(r.uniform(s_.radius_min, s_.radius_max));
      const double m = o.radius + 2;
      if (2 * m >= s_.size.width || 2 * m >= s_.size.height) continue;
      o.center = cv::Point2f(float(r.uniform(m, s_.size.width - m)),
                             float(r.uniform(m, s_.size.height - m)));
      placed = std::all_of(out.objects.begin(), out.objects.end(), [&](const TargetObject& p) {
        return cv::norm(p.center - o.center) > p.radius + o.radius + 6;
      });
    }
    if (!placed) continue;
    o.box = draw(o, r.next(), canvas_);
    out.objects.push_back(o);
  }
  std::stable_partition(out.objects.begin(), out.objects.end(),
                        [](const TargetObject& o) { return is_target(o.shape); });
  add_noise(r, canvas_);
  if (bgr) {
    canvas_.convertTo(gray_, CV_8U);
    cv::cvtColor(gray_, out.image, cv::COLOR_GRAY2BGR);
  } else {
    canvas_.convertTo(out.image, CV_8U);
  }
}

void TargetScene::patch(std::uint64_t index, bool target, const TargetPatchSettings& p,
                        TargetFrame& out) {
  SplitMix64 r(stream_seed(s_.seed, index, kPatch));
  TargetObject o;
  o.radius = float(r.uniform(s_.radius_min, s_.radius_max));
  const bool object = target || r.uniform() < p.decoy_share;
  o.shape = target ? TargetShape(r.below(kTargetShapes))
                   : TargetShape(kTargetShapes + int(r.below(kShapes - kTargetShapes)));
  o.aspect = float(std::cos(radians(r.uniform(0, s_.tilt_max_deg))));
  o.angle = float(r.uniform(0, 180));
  // A canvas with room for the box however the jitter moves it.
  const int side = 2 * int(std::ceil(o.radius * (p.margin * (1 + p.jitter) + p.jitter))) + 8;
  const cv::Size canvas(std::min(side, texture_.cols), std::min(side, texture_.rows));
  ground(r.next(), canvas, canvas_);
  o.center = cv::Point2f(canvas.width / 2.0f, canvas.height / 2.0f);
  out.objects.clear();
  const std::uint64_t shape_seed = r.next();
  if (object) {
    o.box = draw(o, shape_seed, canvas_);
    out.objects.push_back(o);
  }
  add_noise(r, canvas_);
  // The box a detector would propose: the centre and radius off by up to `jitter`.
  const double R = o.radius * r.uniform(1 - p.jitter, 1 + p.jitter);
  const cv::Point2d at(o.center.x + o.radius * r.uniform(-p.jitter, p.jitter),
                       o.center.y + o.radius * r.uniform(-p.jitter, p.jitter));
  const cv::Rect box = square_around(at, 2 * R * p.margin) & cv::Rect(cv::Point(), canvas);
  canvas_(box).convertTo(gray_, CV_8U);
  cv::resize(gray_, out.image, cv::Size(p.size, p.size), 0, 0, cv::INTER_AREA);
}

}  // namespace kestrel::vision
