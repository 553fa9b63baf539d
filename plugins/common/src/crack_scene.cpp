#include <algorithm>
#include <cmath>
#include <kestrel/vision/crack_scene.hpp>
#include <kestrel/vision/geometry.hpp>
#include <kestrel/vision/random.hpp>
#include <numbers>
#include <opencv2/imgproc.hpp>

// The per-pixel loops below are written to vectorise; GCC's -O2 leaves them scalar (its "very
// cheap" vectoriser cost model), which triples a frame's time.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("tree-vectorize", "vect-cost-model=dynamic")
#endif

namespace kestrel::vision {

namespace {

// Texture margin on each side of the frame: frames take the texture at a random offset, so
// the frames of one seed differ in texture too.
constexpr int kMargin = 64;
// Patches are rendered on a canvas this much larger than the patch, so that a rotation or a
// scale of the augmentation never reaches past its border.
constexpr double kCanvas = 1.5;
// Sub-pixel drawing: OpenCV's fixed-point coordinates (geometry.hpp).
cv::Point fixed(cv::Point2d p) { return subpixel(p); }

double smoothstep(double x) {
  x = std::clamp(x, 0.0, 1.0);
  return x * x * (3 - 2 * x);
}

cv::Point2d random_point(SplitMix64& r, cv::Size size) {
  return {r.uniform(0, size.width), r.uniform(0, size.height)};
}

// Where a distractor goes: at `at` give or take `jitter`, or anywhere in the canvas.
cv::Point2d place(SplitMix64& r, cv::Size size, const cv::Point2d* at, double jitter) {
  if (!at) return random_point(r, size);
  return *at + cv::Point2d(r.uniform(-jitter, jitter), r.uniform(-jitter, jitter));
}

// Both ends of a straight line through `c` at `angle` that crosses the whole canvas.
std::pair<cv::Point2d, cv::Point2d> across(cv::Point2d c, double angle, cv::Size size) {
  double reach = std::hypot(size.width, size.height);
  cv::Point2d d(std::cos(angle) * reach, std::sin(angle) * reach);
  return {c - d, c + d};
}

}  // namespace

// The per-render drawing state: what a crack or a distractor needs to draw itself.
struct CrackScene::Layers {
  SplitMix64& r;
  cv::Mat& dark;   // CV_8U, darkening as a share of the pixel, 255 = black
  cv::Mat& light;  // CV_8U, lightening, 255 = twice as bright
  cv::Mat& shade;  // CV_32F multiplier, made on the first shadow
  bool& shaded;
  cv::Mat& truth;        // CV_8U 0 / 255
  cv::Mat& distractors;  // CV_8U 0 / 255
  cv::Mat& blob;         // a stain's work buffers
  cv::Mat& small;
  double width_min, width_max, branch_rate;
  bool patch;     // sizes for a patch canvas rather than a frame
  int drawn = 0;  // distractor objects

  cv::Size size() const { return dark.size(); }

  // One crack half from `p` heading `angle`, `length` px: a random walk that meanders
  // around its heading (a mean-reverting deviation), its width and darkness drifting along
  // it, thinning to a pixel at its tip, branching now and then (depth < 2).
  void crack_walk(cv::Point2d p, double angle, double length, double width, double darkness,
                  int depth) {
    const double step = 2.5;
    const int steps = std::max(2, int(length / step));
    const double branch_p = depth < 2 ? branch_rate / steps / (depth + 1) : 0;
    const double taper_steps = std::min(12.0, steps / 2.0);
    double dev = 0, heading = angle, wdev = 0, ddev = 0;
    const cv::Rect keep(-20, -20, size().width + 40, size().height + 40);
    for (int k = 0; k < steps; ++k) {
      dev = 0.85 * dev + 0.3 * r.normal();
      heading += 0.02 * r.normal();
      wdev = 0.9 * wdev + 0.2 * r.normal();
      ddev = 0.9 * ddev + 0.03 * r.normal();
      double a = heading + dev;
      cv::Point2d q = p + cv::Point2d(std::cos(a), std::sin(a)) * step;
      double taper = std::min(1.0, (steps - k) / taper_steps);
      double w = std::max(1.0, std::clamp(width + wdev, width_min, width_max) * taper);
      int thickness = std::max(1, int(std::lround(w)));
      // Thin stretches are shallower, so they look lighter.
      double d = std::clamp(darkness + ddev, 0.25, 0.85) * (0.75 + 0.25 * std::min(1.0, w / 3));
      cv::line(dark, fixed(p), fixed(q), cv::Scalar(d * 255), thickness, cv::LINE_AA,
               kSubpixelShift);
      cv::line(truth, fixed(p), fixed(q), cv::Scalar(255), thickness, cv::LINE_8, kSubpixelShift);
      if (r.uniform() < branch_p) {
        double side = r.uniform() < 0.5 ? -1 : 1;
        crack_walk(q, a + side * r.uniform(0.35, 1.1), (steps - k) * step * r.uniform(0.3, 0.8),
                   std::max(1.0, w * 0.6), darkness * 0.9, depth + 1);
      }
      p = q;
      if (!keep.contains(cv::Point(p))) break;
    }
  }

  // A crack through `c`: two halves walking away from it in opposite directions.
  void crack(cv::Point2d c, double length) {
    double angle = r.uniform(0, 2 * std::numbers::pi);
    // More thin cracks than wide ones, as on a real surface.
    double width = width_min + (width_max - width_min) * std::pow(r.uniform(), 1.5);
    double darkness = r.uniform(0.3, 0.75);
    double split = r.uniform(0.3, 0.7);
    crack_walk(c, angle, length * split, width, darkness, 0);
    crack_walk(c, angle + std::numbers::pi, length * (1 - split), width, darkness, 0);
  }

  // A stain: a few overlapping ellipses blurred into one soft dark blob. Its mask is where
  // it darkens by at least 40% of its peak.
  void stain(cv::Point2d c) {
    double radius = patch ? r.uniform(8, 22) : r.uniform(10, 45);
    double darkness = r.uniform(0.2, 0.5);
    // Drawn and blurred at a quarter of the size, then scaled up: the blur is what costs.
    constexpr int q = 4;
    // Room for the ellipses (1.3 radii from the centre at most) and the blur (0.75 more).
    const int small_half = int(radius * 2.1 / q) + 2, half = small_half * q;
    small.create(2 * small_half, 2 * small_half, CV_8U);
    small.setTo(0);
    int parts = 3 + int(r.below(4));
    for (int i = 0; i < parts; ++i) {
      cv::Point2d at(small_half + radius * r.uniform(-0.5, 0.5) / q,
                     small_half + radius * r.uniform(-0.5, 0.5) / q);
      cv::Size axes(int(radius * r.uniform(0.35, 0.8) * 16 / q) + 8,
                    int(radius * r.uniform(0.35, 0.8) * 16 / q) + 8);
      cv::ellipse(small, fixed(at), axes, r.uniform(0, 180), 0, 360, cv::Scalar(255), cv::FILLED,
                  cv::LINE_AA, kSubpixelShift);
    }
    cv::GaussianBlur(small, small, cv::Size(), radius * 0.25 / q);
    cv::resize(small, blob, cv::Size(2 * half, 2 * half), 0, 0, cv::INTER_LINEAR);
    cv::Rect at(int(c.x) - half, int(c.y) - half, 2 * half, 2 * half);
    cv::Rect clip = at & cv::Rect(cv::Point(), size());
    const int level = int(darkness * 255);
    for (int y = clip.y; y < clip.y + clip.height; ++y) {
      const uchar* b = blob.ptr(y - at.y);
      uchar* dk = dark.ptr(y);
      uchar* m = distractors.ptr(y);
      for (int x = clip.x; x < clip.x + clip.width; ++x) {
        const int blob_value = b[x - at.x];
        uchar v = uchar(blob_value * level / 255);
        dk[x] = std::max(dk[x], v);
        if (blob_value > 102) m[x] = 255;
      }
    }
    ++drawn;
  }

  // A joint: a straight line across the canvas, one width and one darkness all along (what
  // tells it from a crack), nearly along an axis as a saw cut would be.
  void joint(cv::Point2d c, double angle) {
    int width = 2 + int(r.below(4));
    double darkness = r.uniform(0.3, 0.55);
    auto [a, b] = across(c, angle, size());
    cv::line(dark, fixed(a), fixed(b), cv::Scalar(darkness * 255), width, cv::LINE_AA,
             kSubpixelShift);
    cv::line(distractors, fixed(a), fixed(b), cv::Scalar(255), width, cv::LINE_8, kSubpixelShift);
    ++drawn;
  }

  // A shadow: a half-plane with a soft edge, or a soft ellipse. Its mask is where it darkens
  // by at least half its depth.
  void shadow(cv::Point2d c) {
    if (!shaded) {
      shade.create(size(), CV_32F);
      shade.setTo(1.0f);
      shaded = true;
    }
    double depth = r.uniform(0.25, 0.5);
    if (r.uniform() < 0.5) {
      double angle = r.uniform(0, 2 * std::numbers::pi), nx = std::cos(angle), ny = std::sin(angle);
      double soft = patch ? r.uniform(10, 60) : r.uniform(30, 160);
      const float fx = float(nx / soft), fy = float(ny / soft), d = float(depth);
      for (int y = 0; y < size().height; ++y) {
        float* s = shade.ptr<float>(y);
        uchar* m = distractors.ptr(y);
        const float row = fy * float(y - c.y) - fx * float(c.x) + 0.5f;
        for (int x = 0; x < size().width; ++x) {
          float u = std::clamp(row + fx * float(x), 0.0f, 1.0f);
          s[x] *= 1 - d * u * u * (3 - 2 * u);
          m[x] = u >= 0.5f ? 255 : m[x];
        }
      }
    } else {
      double ra = patch ? r.uniform(25, 60) : r.uniform(60, 200), rb = ra * r.uniform(0.5, 1);
      double angle = r.uniform(0, std::numbers::pi), ca = std::cos(angle), sa = std::sin(angle);
      cv::Rect clip = cv::Rect(int(c.x - ra), int(c.y - ra), int(2 * ra) + 1, int(2 * ra) + 1) &
                      cv::Rect(cv::Point(), size());
      for (int y = clip.y; y < clip.y + clip.height; ++y) {
        float* s = shade.ptr<float>(y);
        uchar* m = distractors.ptr(y);
        for (int x = clip.x; x < clip.x + clip.width; ++x) {
          double u = ((x - c.x) * ca + (y - c.y) * sa) / ra;
          double v = (-(x - c.x) * sa + (y - c.y) * ca) / rb;
          double rho = std::sqrt(u * u + v * v);
          double cover = 1 - smoothstep((rho - 0.4) / 0.6);
          s[x] *= float(1 - depth * cover);
          if (cover >= 0.5) m[x] = 255;
        }
      }
    }
    ++drawn;
  }

  // A scratch: a thin straight line, lighter than the concrete (mostly) or faintly dark.
  void scratch(cv::Point2d c, bool long_one) {
    double angle = r.uniform(0, std::numbers::pi);
    double length = long_one ? std::hypot(size().width, size().height) : r.uniform(30, 200);
    cv::Point2d d(std::cos(angle) * length / 2, std::sin(angle) * length / 2);
    int width = r.uniform() < 0.2 ? 2 : 1;
    if (r.uniform() < 0.6) {
      cv::line(light, fixed(c - d), fixed(c + d), cv::Scalar(r.uniform(0.08, 0.25) * 255), width,
               cv::LINE_AA, kSubpixelShift);
    } else {
      cv::line(dark, fixed(c - d), fixed(c + d), cv::Scalar(r.uniform(0.05, 0.15) * 255), width,
               cv::LINE_AA, kSubpixelShift);
    }
    cv::line(distractors, fixed(c - d), fixed(c + d), cv::Scalar(255), width, cv::LINE_8,
             kSubpixelShift);
    ++drawn;
  }

  // One distractor of a random kind at `at` (give or take `jitter`), or anywhere.
  void any_distractor(const cv::Point2d* at, double jitter) {
    switch (r.below(4)) {
      case 0:
        stain(place(r, size(), at, jitter));
        break;
      case 1:
        joint(place(r, size(), at, jitter), r.uniform(0, std::numbers::pi));
        break;
      case 2:
        shadow(place(r, size(), at, jitter));
        break;
      default:
        scratch(place(r, size(), at, jitter), at != nullptr);
    }
  }
};

CrackScene::CrackScene(const CrackSceneSettings& settings) : s_(settings) {
  cv::Size ts(std::max(512, s_.size.width + 2 * kMargin),
              std::max(512, s_.size.height + 2 * kMargin));
  SplitMix64 r(stream_seed(s_.seed, 0, 1));
  // The concrete of this seed: its brightness and how coarse its grain is.
  const double mean = r.uniform(125, 165), grain = r.uniform(0.7, 1.3);
  texture_ = cv::Mat(ts, CV_32F, cv::Scalar(mean));
  // Multi-scale noise: coarse mottling down to fine grain, each octave a random grid
  // upsampled with cubic interpolation.
  const struct {
    int cell;
    double amplitude;
  } octaves[] = {{96, 9}, {24, 6}, {6, 4}, {2, 3}};
  cv::Mat small, big;
  for (const auto& o : octaves) {
    small.create(ts.height / o.cell + 4, ts.width / o.cell + 4, CV_32F);
    for (int y = 0; y < small.rows; ++y) {
      float* p = small.ptr<float>(y);
      for (int x = 0; x < small.cols; ++x) p[x] = float(r.normal() * o.amplitude * grain);
    }
    cv::resize(small, big, cv::Size(small.cols * o.cell, small.rows * o.cell), 0, 0,
               cv::INTER_CUBIC);
    texture_ += big(cv::Rect(o.cell, o.cell, ts.width, ts.height));
  }
  // Aggregate: small stones lighter or darker than the paste; then pores, small dark holes.
  cv::Mat aggregate(ts, CV_32F, cv::Scalar(0));
  const double area = double(ts.area());
  for (int i = 0, n = int(area / 90); i < n; ++i) {
    double u = r.uniform();
    double radius = 0.8 + 3.0 * u * u;
    cv::circle(aggregate, fixed(random_point(r, ts)), int(radius * 16),
               cv::Scalar(r.normal() * 10 * grain), cv::FILLED, cv::LINE_8, kSubpixelShift);
  }
  for (int i = 0, n = int(area / 700); i < n; ++i) {
    cv::circle(aggregate, fixed(random_point(r, ts)), int(r.uniform(0.6, 2.2) * 16),
               cv::Scalar(-r.uniform(20, 50)), cv::FILLED, cv::LINE_8, kSubpixelShift);
  }
  cv::GaussianBlur(aggregate, aggregate, cv::Size(), 0.7);
  texture_ += aggregate;
  noise_.create(ts, CV_32F);
  cv::RNG(stream_seed(s_.seed, 0, 2)).fill(noise_, cv::RNG::NORMAL, 0, 1);
}

CrackScene::Layers CrackScene::begin(SplitMix64& r, cv::Size size, cv::Mat& truth,
                                     cv::Mat& distractors, bool patch) {
  for (cv::Mat* m : {&dark_, &light_, &truth, &distractors}) {
    m->create(size, CV_8U);
    m->setTo(0);
  }
  shaded_ = false;
  return Layers{r,
                dark_,
                light_,
                shade_,
                shaded_,
                truth,
                distractors,
                blob_,
                stain_,
                s_.crack_width_min,
                s_.crack_width_max,
                s_.branch_rate,
                patch};
}

// Writes `image` from the texture at `texture_at`, the layers, the lighting (gain times a
// linear gradient of `slope` per frame width / height) and the noise field at `noise_at`.
// Branch-free inner loops that the compiler can vectorise: this is most of a frame's time.
void CrackScene::compose(cv::Size size, cv::Point texture_at, cv::Point noise_at, double gain,
                         cv::Vec2d slope, double noise_sigma, bool bgr, cv::Mat& image) {
  cv::Mat& gray = bgr ? gray_ : image;
  gray.create(size, CV_8U);
  const float sigma = float(noise_sigma), k = 1.0f / 255;
  const float dx = float(gain * slope[0] / size.width);
  row_.resize(std::size_t(size.width));
  float* v = row_.data();
  for (int y = 0; y < size.height; ++y) {
    const float* t = texture_.ptr<float>(y + texture_at.y) + texture_at.x;
    const float* n = noise_.ptr<float>(y + noise_at.y) + noise_at.x;
    const uchar* dk = dark_.ptr(y);
    const uchar* lt = light_.ptr(y);
    const float row =
        float(gain * (1 + slope[1] * (y - size.height / 2.0) / size.height)) - dx * size.width / 2;
    for (int x = 0; x < size.width; ++x) {
      v[x] = t[x] * (row + dx * float(x)) * (1 - float(dk[x]) * k) * (1 + float(lt[x]) * k);
    }
    if (shaded_) {
      const float* sh = shade_.ptr<float>(y);
      for (int x = 0; x < size.width; ++x) v[x] *= sh[x];
    }
    for (int x = 0; x < size.width; ++x) v[x] += sigma * n[x];
    // OpenCV's saturating conversion is vectorised; a float-to-byte loop is not.
    cv::Mat(1, size.width, CV_32F, v).convertTo(gray.row(y), CV_8U);
  }
  if (bgr) cv::cvtColor(gray, image, cv::COLOR_GRAY2BGR);
}

void CrackScene::frame(std::uint64_t index, bool bgr, CrackFrame& out) {
  const cv::Size size = s_.size;
  SplitMix64 r(stream_seed(s_.seed, index, 3));
  Layers l = begin(r, size, out.truth, out.distractors, false);
  cv::Point texture_at(int(r.below(texture_.cols - size.width + 1)),
                       int(r.below(texture_.rows - size.height + 1)));
  cv::Point noise_at(int(r.below(texture_.cols - size.width + 1)),
                     int(r.below(texture_.rows - size.height + 1)));
  double gain = r.uniform(0.9, 1.1);
  cv::Vec2d slope(r.uniform(-s_.lighting, s_.lighting), r.uniform(-s_.lighting, s_.lighting));

  // Back to front: shadows, scratches, joints, stains, then the cracks over them all.
  for (int i = 0, n = int(r.below(s_.shadows + 1)); i < n; ++i) l.shadow(random_point(r, size));
  for (int i = 0, n = int(r.below(s_.scratches + 1)); i < n; ++i) {
    l.scratch(random_point(r, size), false);
  }
  int joints = int(r.below(s_.joints + 1));
  double joint_angle = (r.below(2) ? std::numbers::pi / 2 : 0) + r.normal() * 0.03;
  cv::Point2d joint_at = random_point(r, size);
  for (int i = 0; i < joints; ++i) {
    // A grid of saw cuts: parallel at a regular spacing, or square to the first.
    if (i > 0 && r.uniform() < 0.5) {
      double spacing = r.uniform(150, 300) * (r.below(2) ? 1 : -1);
      joint_at += cv::Point2d(-std::sin(joint_angle), std::cos(joint_angle)) * spacing;
    } else if (i > 0) {
      joint_angle += std::numbers::pi / 2;
    }
    l.joint(joint_at, joint_angle);
  }
  for (int i = 0, n = int(r.below(s_.stains + 1)); i < n; ++i) l.stain(random_point(r, size));
  out.cracks = s_.cracks_min + int(r.below(s_.cracks_max - s_.cracks_min + 1));
  const double diagonal = std::hypot(size.width, size.height);
  for (int i = 0; i < out.cracks; ++i) {
    l.crack(random_point(r, size), diagonal * r.uniform(0.25, 0.8));
  }
  out.distractors.setTo(0, out.truth);
  out.distractors_drawn = l.drawn;
  compose(size, texture_at, noise_at, gain, slope, s_.noise_sigma, bgr, out.image);
}

void CrackScene::patch(std::uint64_t index, bool crack, const CrackPatchSettings& p,
                       CrackFrame& out) {
  SplitMix64 r(stream_seed(s_.seed, index, 4));
  const int side = int(std::ceil(p.size * kCanvas)) + 2;
  const cv::Size canvas(side, side);
  Layers l = begin(r, canvas, truth_, distractors_, true);
  const cv::Point2d centre(side / 2.0, side / 2.0);
  const double j = p.jitter_px;
  cv::Point texture_at(int(r.below(texture_.cols - side + 1)),
                       int(r.below(texture_.rows - side + 1)));
  cv::Point noise_at(int(r.below(texture_.cols - side + 1)),
                     int(r.below(texture_.rows - side + 1)));
  cv::Vec2d slope(r.uniform(-s_.lighting, s_.lighting), r.uniform(-s_.lighting, s_.lighting));
  slope *= double(side) / s_.size.width;  // the frame's gradient over a patch's width
  out.cracks = 0;
  if (crack) {
    // Some crack patches have a distractor beside the crack, so that a distractor alone
    // never decides the class.
    if (r.uniform() < 0.25) l.any_distractor(nullptr, 0);
    l.crack(centre + cv::Point2d(r.uniform(-j, j), r.uniform(-j, j)), 2.0 * side);
    out.cracks = 1;
  } else if (r.uniform() < p.distractor_share) {
    l.any_distractor(&centre, j);
  }
  distractors_.setTo(0, truth_);
  out.distractors_drawn = l.drawn;
  compose(canvas, texture_at, noise_at, r.uniform(0.9, 1.1), slope,
          p.augment ? 0.0 : s_.noise_sigma, false, canvas_);

  // Augmentation (thesis Table 2.3: affine transforms, translation, Gaussian noise): a
  // rotation about the centre, a mild scale, a mirror, a shift, then brightness, contrast
  // and noise on the patch.
  const double offset = (side - p.size) / 2.0;
  cv::Matx23d m(1, 0, -offset, 0, 1, -offset);
  if (p.augment) {
    cv::Mat rot = cv::getRotationMatrix2D(centre, r.uniform(0, 360), r.uniform(0.9, 1.1));
    cv::Matx33d a(rot.at<double>(0, 0), rot.at<double>(0, 1), rot.at<double>(0, 2),
                  rot.at<double>(1, 0), rot.at<double>(1, 1), rot.at<double>(1, 2), 0, 0, 1);
    if (r.below(2)) a = a * cv::Matx33d(-1, 0, side, 0, 1, 0, 0, 0, 1);
    a = cv::Matx33d(1, 0, -offset + r.uniform(-2, 2), 0, 1, -offset + r.uniform(-2, 2), 0, 0, 1) *
        a;
    m = cv::Matx23d(a(0, 0), a(0, 1), a(0, 2), a(1, 0), a(1, 1), a(1, 2));
  }
  const cv::Size size(p.size, p.size);
  cv::warpAffine(canvas_, out.image, m, size, cv::INTER_LINEAR, cv::BORDER_REFLECT);
  cv::warpAffine(truth_, out.truth, m, size, cv::INTER_NEAREST, cv::BORDER_CONSTANT);
  cv::warpAffine(distractors_, out.distractors, m, size, cv::INTER_NEAREST, cv::BORDER_CONSTANT);
  if (p.augment) {
    double contrast = r.uniform(0.8, 1.2), brightness = r.uniform(-20, 20);
    out.image.convertTo(out.image, CV_8U, contrast, 128 * (1 - contrast) + brightness);
    patch_noise_.create(size, CV_16S);
    cv::RNG(stream_seed(s_.seed, index, 5))
        .fill(patch_noise_, cv::RNG::NORMAL, 0, s_.noise_sigma * r.uniform(0.5, 1.5) + 1e-9);
    cv::add(out.image, patch_noise_, out.image, cv::noArray(), CV_8U);
  }
}

}  // namespace kestrel::vision
