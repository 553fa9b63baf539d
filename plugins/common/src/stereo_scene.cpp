#include "kestrel/vision/stereo_scene.hpp"

#include <algorithm>
#include <cmath>
#include <kestrel/vision/random.hpp>
#include <limits>
#include <numbers>
#include <opencv2/imgproc.hpp>

namespace kestrel::vision {
namespace {

constexpr int kTextureTexels = 1024;    // texels a side; the texture tiles
constexpr double kTexelMetres = 0.01;   // metres a texel
constexpr double kRayEpsilon = 1e-6;
constexpr double kFar = std::numeric_limits<double>::infinity();

// Smooth random noise of n x n cells stretched over kTextureTexels texels, tileable: the cells are
// resized as the middle of a 3 x 3 tiling, so both edges see the same neighbours.
cv::Mat noise_octave(int n, SplitMix64& rng) {
  cv::Mat cells(n, n, CV_32F);
  for (int y = 0; y < n; ++y) {
    for (int x = 0; x < n; ++x) cells.at<float>(y, x) = float(rng.uniform());
  }
  cv::Mat tiled, big;
  cv::repeat(cells, 3, 3, tiled);
  cv::resize(tiled, big, cv::Size(3 * kTextureTexels, 3 * kTextureTexels), 0, 0, cv::INTER_CUBIC);
  return big(cv::Rect(kTextureTexels, kTextureTexels, kTextureTexels, kTextureTexels)).clone();
}

// The texture at (u, v) metres, bilinear, wrapped.
float sample_texture(const cv::Mat& tex, double u, double v) {
  double x = u / kTexelMetres, y = v / kTexelMetres;
  double fx = std::floor(x), fy = std::floor(y);
  float ax = float(x - fx), ay = float(y - fy);
  int x0 = int(std::int64_t(fx) & (kTextureTexels - 1)), y0 = int(std::int64_t(fy) & (kTextureTexels - 1));
  int x1 = (x0 + 1) & (kTextureTexels - 1), y1 = (y0 + 1) & (kTextureTexels - 1);
  const float* r0 = tex.ptr<float>(y0);
  const float* r1 = tex.ptr<float>(y1);
  float top = r0[x0] + ax * (r0[x1] - r0[x0]);
  float bottom = r1[x0] + ax * (r1[x1] - r1[x0]);
  return top + ay * (bottom - top);
}

// Radius of a circle around an object's footprint.
double footprint_radius(const SceneObject& o) {
  return o.shape == SceneObject::Shape::kPole ? o.radius_m : std::hypot(o.half_m.x, o.half_m.y);
}

}  // namespace

cv::Matx33d world_to_body(double roll, double pitch, double yaw) {
  double cr = std::cos(roll), sr = std::sin(roll), cp = std::cos(pitch), sp = std::sin(pitch);
  double cy = std::cos(yaw), sy = std::sin(yaw);
  cv::Matx33d rx(1, 0, 0, 0, cr, sr, 0, -sr, cr);
  cv::Matx33d ry(cp, 0, -sp, 0, 1, 0, sp, 0, cp);
  cv::Matx33d rz(cy, sy, 0, -sy, cy, 0, 0, 0, 1);
  return rx * ry * rz;
}

// The first surface a ray meets: its depth and where on the surface's texture it lands.
struct StereoScene::Hit {
  double t = kFar;   // depth along the optical axis (the ray's forward component is 1)
  double u = 0, v = 0;
  float albedo = 0.5f;
  float contrast = 0.6f;
};

StereoScene::StereoScene(const StereoSceneSettings& s) : s_(s) {
  SplitMix64 rng(stream_seed(s.seed, 0, 0x57e5e0));
  texture_ = cv::Mat::zeros(kTextureTexels, kTextureTexels, CV_32F);
  const std::pair<int, float> octaves[] = {{16, 0.45f}, {64, 0.3f}, {256, 0.25f}};
  for (auto [cells, weight] : octaves) texture_ += weight * noise_octave(cells, rng);
  cv::normalize(texture_, texture_, 0, 1, cv::NORM_MINMAX);

  SplitMix64 place(stream_seed(s.seed, 1, 0x57e5e0));
  auto fits = [&](const SceneObject& o) {
    for (const SceneObject& other : objects_) {
      double gap = cv::norm(o.centre - other.centre) - footprint_radius(o) - footprint_radius(other);
      if (gap < s.min_gap_m) return false;
    }
    return true;
  };
  int texture_offset = 1;
  auto add = [&](SceneObject o) {
    o.height_m = s.object_height_m;
    o.texture_offset = texture_offset++;
    objects_.push_back(o);
  };
  if (s.layout == "field") {
    for (int tries = 0; int(objects_.size()) < s.obstacles && tries < 100 * s.obstacles;
         ++tries) {
      SceneObject o;
      o.centre = {place.uniform(s.field_start_m, s.field_start_m + s.field_length_m),
                  place.uniform(-s.field_width_m, s.field_width_m)};
      if (place.uniform() < 0.5) {
        o.shape = SceneObject::Shape::kPole;
        o.radius_m = place.uniform(0.08, 0.25);
      } else {
        o.shape = SceneObject::Shape::kBox;
        o.half_m = {place.uniform(0.2, 0.5), place.uniform(0.2, 0.6)};
        o.yaw = place.uniform(0, std::numbers::pi);
      }
      o.albedo = float(place.uniform(0.45, 0.95));
      if (fits(o)) add(o);
    }
  } else if (s.layout == "pair") {
    SceneObject a, b;
    a.centre = {4.0, 0.0};
    b.centre = {6.0, 0.35};
    a.radius_m = b.radius_m = 0.2;
    a.albedo = 0.85f;
    b.albedo = 0.6f;
    add(a);
    add(b);
  } else if (s.layout == "landmark") {
    SceneObject box;
    box.shape = SceneObject::Shape::kBox;
    box.centre = {5.0, 0.0};
    box.half_m = {0.3, 0.4};
    box.albedo = 0.8f;
    add(box);
  }
}

float StereoScene::shade(const Hit& h) const {
  float t = sample_texture(texture_, h.u, h.v);
  return 255.0f * h.albedo * ((1.0f - h.contrast) + h.contrast * t);
}

void StereoScene::render(const CameraPose& pose, const StereoCamera& cam, double offset_m,
                         double noise_sigma, cv::RNG& rng, cv::Mat& gray, cv::Mat* depth,
                         StereoRenderWork& work) const {
  const cv::Matx33d body_to_world = world_to_body(pose.roll, pose.pitch, pose.yaw).t();
  // The camera's centre: the left one's, moved along the body's right axis.
  const cv::Vec3d right = body_to_world * cv::Vec3d(0, 1, 0);
  const cv::Vec3d c = cv::Vec3d(pose.north, pose.east, -pose.height) + offset_m * right;
  const double half = s_.half_side_m;
  const bool level = pose.roll == 0 && pose.pitch == 0;
  gray.create(cam.size, CV_8U);
  if (depth) depth->create(cam.size, CV_32F);

  // The entries of the horizontal ray (dn, de) into every object, sorted by depth: a flat
  // list of (t, u, object index) triples in work.hits.
  auto entries = [&](double dn, double de) {
    work.hits.clear();
    for (std::size_t i = 0; i < objects_.size(); ++i) {
      const SceneObject& o = objects_[i];
      double pn = c[0] - o.centre.x, pe = c[1] - o.centre.y, t = kFar, u = 0;
      if (o.shape == SceneObject::Shape::kPole) {
        double a = dn * dn + de * de, b = 2 * (pn * dn + pe * de);
        double k = pn * pn + pe * pe - o.radius_m * o.radius_m;
        double disc = b * b - 4 * a * k;
        if (k <= 0 || disc < 0 || a < kRayEpsilon) continue;
        t = (-b - std::sqrt(disc)) / (2 * a);
        if (t <= kRayEpsilon) continue;
        u = o.radius_m * (std::atan2(pe + t * de, pn + t * dn) + std::numbers::pi);
      } else {
        double cy = std::cos(o.yaw), sy = std::sin(o.yaw);
        double ln = pn * cy + pe * sy, le = -pn * sy + pe * cy;
        double wn = dn * cy + de * sy, we = -dn * sy + de * cy;
        double t0 = -kFar, t1 = kFar;
        int face = 0;
        bool miss = false;
        for (int axis = 0; axis < 2 && !miss; ++axis) {
          double p = axis == 0 ? ln : le, w = axis == 0 ? wn : we;
          double h = axis == 0 ? o.half_m.x : o.half_m.y;
          if (std::abs(w) < kRayEpsilon) {
            miss = std::abs(p) > h;
            continue;
          }
          double ta = (-h - p) / w, tb = (h - p) / w;
          if (ta > tb) std::swap(ta, tb);
          if (ta > t0) {
            t0 = ta;
            face = axis;
          }
          t1 = std::min(t1, tb);
        }
        if (miss || t0 > t1 || t0 <= kRayEpsilon) continue;
        t = t0;
        // Along the face met: the other axis's coordinate, each face of its own texture.
        u = face == 0 ? le + t * we + 3.0 : ln + t * wn + 7.0;
      }
      work.hits.insert(work.hits.end(), {t, u, double(i)});
    }
    // Insertion sort of the triples: a handful per ray.
    for (std::size_t i = 3; i < work.hits.size(); i += 3) {
      for (std::size_t j = i; j >= 3 && work.hits[j] < work.hits[j - 3]; j -= 3) {
        std::swap_ranges(work.hits.begin() + long(j), work.hits.begin() + long(j) + 3,
                         work.hits.begin() + long(j) - 3);
      }
    }
  };
  // Where the horizontal ray (dn, de) leaves the hall: its walls are infinitely high, so
  // every ray ends on one if nothing else. Sets which wall (north/south or east/west).
  auto wall = [&](double dn, double de, bool& north_south) {
    double tn = dn > kRayEpsilon ? (half - c[0]) / dn : dn < -kRayEpsilon ? (-half - c[0]) / dn : kFar;
    double te = de > kRayEpsilon ? (half - c[1]) / de : de < -kRayEpsilon ? (-half - c[1]) / de : kFar;
    north_south = tn < te;
    return std::min(tn, te);
  };
  // The first surface of the ray (dn, de, dd) given its object entries, the depth tw of its
  // wall and tf of the floor.
  auto resolve = [&](const double* hits, std::size_t n_hits, double dn, double de, double dd,
                     double tw, bool north_south, double tf) {
    Hit h;
    for (std::size_t i = 0; i < n_hits; i += 3) {
      double t = hits[i];
      if (t >= tf || t >= tw) break;
      double down = c[2] + t * dd;
      const SceneObject& o = objects_[std::size_t(hits[i + 2])];
      if (down <= 0 && down >= -o.height_m) {
        h.t = t;
        h.u = hits[i + 1] + 11.0 * o.texture_offset;
        h.v = -down;
        h.albedo = o.albedo;
        return h;
      }
    }
    if (tf < tw) {
      h.t = tf;
      h.u = c[0] + tf * dn;
      h.v = c[1] + tf * de;
      h.albedo = 0.55f;
      h.contrast = 0.5f;
    } else {
      h.t = tw;
      h.u = north_south ? c[1] + tw * de + 101.0 : c[0] + tw * dn + 203.0;
      h.v = -(c[2] + tw * dd);
      h.albedo = 0.4f;
      h.contrast = 0.45f;
    }
    return h;
  };

  const double f = cam.focal_px, cx = cam.principal.x, cy = cam.principal.y;
  const int rows = cam.size.height, cols = cam.size.width;
  // Level: a column's horizontal ray, its entries and its wall are the same on every row;
  // only the floor's depth changes, h / yn. They are found once a column.
  if (level) {
    work.column_dir.resize(std::size_t(cols));
    work.column_wall.resize(std::size_t(cols));
    work.column_north_south.resize(std::size_t(cols));
    work.column_start.assign(std::size_t(cols) + 1, 0);
    work.column_hits.clear();
    for (int x = 0; x < cols; ++x) {
      const cv::Vec3d column = body_to_world * cv::Vec3d(1, (x - cx) / f, 0);
      const auto k = std::size_t(x);
      work.column_dir[k] = {column[0], column[1]};
      entries(column[0], column[1]);
      work.column_hits.insert(work.column_hits.end(), work.hits.begin(), work.hits.end());
      work.column_start[k + 1] = work.column_hits.size();
      bool north_south = false;
      work.column_wall[k] = wall(column[0], column[1], north_south);
      work.column_north_south[k] = north_south;
    }
  }
  for (int y = 0; y < rows; ++y) {
    const double yn = (y - cy) / f;
    std::uint8_t* out = gray.ptr<std::uint8_t>(y);
    float* metres = depth ? depth->ptr<float>(y) : nullptr;
    for (int x = 0; x < cols; ++x) {
      const auto k = std::size_t(x);
      cv::Vec3d w;
      const double* hits;
      std::size_t n_hits;
      bool north_south = false;
      double tw;
      if (level) {
        w = {work.column_dir[k][0], work.column_dir[k][1], yn};
        hits = work.column_hits.data() + work.column_start[k];
        n_hits = work.column_start[k + 1] - work.column_start[k];
        tw = work.column_wall[k];
        north_south = work.column_north_south[k];
      } else {
        w = body_to_world * cv::Vec3d(1, (x - cx) / f, yn);
        entries(w[0], w[1]);
        hits = work.hits.data();
        n_hits = work.hits.size();
        tw = wall(w[0], w[1], north_south);
      }
      const double tf = w[2] > kRayEpsilon ? -c[2] / w[2] : kFar;
      const Hit h = resolve(hits, n_hits, w[0], w[1], w[2], tw, north_south, tf);
      out[x] = cv::saturate_cast<std::uint8_t>(shade(h));
      if (metres) metres[x] = float(h.t);
    }
  }
  if (noise_sigma > 0) {
    work.noise.create(cam.size, CV_16S);
    rng.fill(work.noise, cv::RNG::NORMAL, 0, noise_sigma);
    cv::add(gray, work.noise, gray, cv::noArray(), CV_8U);
  }
}

double StereoScene::clearance(cv::Point2d p) const {
  double best = kFar;
  for (const SceneObject& o : objects_) {
    cv::Point2d d = p - o.centre;
    double dist;
    if (o.shape == SceneObject::Shape::kPole) {
      dist = cv::norm(d) - o.radius_m;
    } else {
      double cy = std::cos(o.yaw), sy = std::sin(o.yaw);
      double ln = std::abs(d.x * cy + d.y * sy) - o.half_m.x;
      double le = std::abs(-d.x * sy + d.y * cy) - o.half_m.y;
      dist = std::hypot(std::max(ln, 0.0), std::max(le, 0.0)) + std::min(std::max(ln, le), 0.0);
    }
    best = std::min(best, dist);
  }
  return best;
}

}  // namespace kestrel::vision
