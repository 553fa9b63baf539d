#include "kestrel/vision/crack_segment.hpp"

#include <algorithm>
#include <cmath>
#include <opencv2/imgproc.hpp>

namespace kestrel::vision {
namespace {

cv::Mat disc(int size) { return cv::getStructuringElement(cv::MORPH_ELLIPSE, {size, size}); }

int root(std::vector<int>& parent, int i) {
  while (parent[i] != i) i = parent[i] = parent[parent[i]];
  return i;
}

// A bright colour per label, the same for the same label in every frame.
cv::Vec3b colour_of(int label) {
  const auto h = static_cast<unsigned>(label) * 2654435761u;
  return {static_cast<uchar>(60 + (h >> 8) % 196), static_cast<uchar>(60 + (h >> 16) % 196),
          static_cast<uchar>(60 + (h >> 24) % 196)};
}

// Per bound candidate (indexed by its root label).
enum Sum { kArea, kAreaGray, kRim, kRimGray, kSx, kSy, kSxx, kSxy, kSyy, kSums };

// Fig 2.22 on a set of pixels (y * cols + x): a profile perpendicular to their principal axis
// every `step` px; each profile's dip centre (its pixels' offsets from the axis weighted by
// how much darker than the rim they are); the RMS distance of those centres from their
// least-squares line, in pixels. -1 when the pixels span fewer than 4 profiles.
double dip_wander(const cv::Mat& gray, const int* pixels, int n, double rim_mean, int step,
                  std::vector<double>& slices) {
  if (n <= 0) return -1;
  double sx = 0, sy = 0, sxx = 0, sxy = 0, syy = 0;
  for (int i = 0; i < n; ++i) {
    const double x = pixels[i] % gray.cols, y = pixels[i] / gray.cols;
    sx += x, sy += y, sxx += x * x, sxy += x * y, syy += y * y;
  }
  const double cx = sx / n, cy = sy / n;
  const double angle =
      0.5 * std::atan2(2 * (sxy / n - cx * cy), (sxx / n - cx * cx) - (syy / n - cy * cy));
  const double ax = std::cos(angle), ay = std::sin(angle);
  double tmin = 1e18, tmax = -1e18;
  for (int i = 0; i < n; ++i) {
    const double t = (pixels[i] % gray.cols - cx) * ax + (pixels[i] / gray.cols - cy) * ay;
    tmin = std::min(tmin, t);
    tmax = std::max(tmax, t);
  }
  const int bins = static_cast<int>((tmax - tmin) / step) + 1;
  if (bins < 4) return -1;
  slices.assign(2 * static_cast<std::size_t>(bins), 0.0);
  for (int i = 0; i < n; ++i) {
    const int x = pixels[i] % gray.cols, y = pixels[i] / gray.cols;
    const double t = (x - cx) * ax + (y - cy) * ay, u = -(x - cx) * ay + (y - cy) * ax;
    const double w = std::max(0.0, rim_mean - gray.at<uchar>(y, x));
    const int b = std::min(bins - 1, static_cast<int>((t - tmin) / step));
    slices[2 * b] += w;
    slices[2 * b + 1] += w * u;
  }
  double st = 0, su = 0, stt = 0, stu = 0, m = 0;
  for (int b = 0; b < bins; ++b) {
    if (slices[2 * b] <= 0) continue;
    const double u = slices[2 * b + 1] / slices[2 * b];
    st += b, su += u, stt += double(b) * b, stu += b * u, ++m;
  }
  if (m < 4) return -1;
  const double den = m * stt - st * st;
  const double slope = den != 0 ? (m * stu - st * su) / den : 0;
  const double icpt = (su - slope * st) / m;
  double ss = 0;
  for (int b = 0; b < bins; ++b) {
    if (slices[2 * b] <= 0) continue;
    const double r = slices[2 * b + 1] / slices[2 * b] - (icpt + slope * b);
    ss += r * r;
  }
  return std::sqrt(ss / m);
}

}  // namespace

void segment_cracks(const cv::Mat& gray, const cv::Mat& colour, const CrackSegmentSettings& s,
                    CrackWork& w, cv::Mat& mask, Contours* candidates, CrackSteps* steps) {
  CV_Assert(gray.type() == CV_8UC1);
  const int rows = gray.rows, cols = gray.cols;

  // 1. Erode: a dark line grows by the kernel's radius on each side, a light speck shrinks.
  if (s.erode_size > 1) {
    cv::erode(gray, w.eroded, disc(s.erode_size));
  } else {
    gray.copyTo(w.eroded);
  }
  // 2. Otsu. The thesis thresholds the eroded image itself; on a surface whose lighting
  // changes across the frame (shadows, a gradient) that level splits light from shade, so by
  // default it thresholds how much darker each pixel is than the crack-free surface around
  // it (the eroded image closed by a square wider than any crack: a black-hat).
  if (s.background_size > 1) {
    cv::morphologyEx(
        w.eroded, w.surface, cv::MORPH_CLOSE,
        cv::getStructuringElement(cv::MORPH_RECT, {s.background_size, s.background_size}));
    cv::subtract(w.surface, w.eroded, w.feature);
    w.otsu_level = cv::threshold(w.feature, w.binary, 0, 255, cv::THRESH_BINARY | cv::THRESH_OTSU);
    if (s.otsu_scale != 1.0) {
      cv::threshold(w.feature, w.binary, w.otsu_level * s.otsu_scale, 255, cv::THRESH_BINARY);
    }
  } else {
    w.otsu_level =
        cv::threshold(w.eroded, w.binary, 0, 255, cv::THRESH_BINARY_INV | cv::THRESH_OTSU);
    if (s.otsu_scale != 1.0) {
      cv::threshold(w.eroded, w.binary, w.otsu_level * s.otsu_scale, 255, cv::THRESH_BINARY_INV);
    }
  }
  // 3. Erode and dilate: specks of texture narrower than the kernel go.
  if (s.open_size > 1) {
    cv::morphologyEx(w.binary, w.opened, cv::MORPH_OPEN, disc(s.open_size));
  } else {
    w.binary.copyTo(w.opened);
  }
  // 4. Contours as markers: each seed contour its own label 1..n, filled; the background
  // label n + 1 where no seed lies within `band` pixels; 0 (undecided) between.
  cv::findContours(w.opened, w.contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_SIMPLE);
  w.markers.create(rows, cols, CV_32S);
  w.markers = 0;
  int n = 0;
  for (std::size_t i = 0; i < w.contours.size(); ++i) {
    if (cv::contourArea(w.contours[i]) < s.min_area) continue;
    // fillPoly, not drawContours: drawContours(index) walks the whole list at every call.
    const cv::Point* pts = w.contours[i].data();
    const int npts = static_cast<int>(w.contours[i].size());
    cv::fillPoly(w.markers, &pts, &npts, 1, cv::Scalar(++n));
  }
  w.seeds_kept = n;
  const int background = n + 1;
  w.seeds.create(rows, cols, CV_8U);
  for (int y = 0; y < rows; ++y) {
    const int* m = w.markers.ptr<int>(y);
    uchar* d = w.seeds.ptr(y);
    for (int x = 0; x < cols; ++x) d[x] = m[x] > 0 ? 255 : 0;
  }
  cv::dilate(w.seeds, w.grown,
             cv::getStructuringElement(cv::MORPH_RECT, {2 * s.band + 1, 2 * s.band + 1}));
  for (int y = 0; y < rows; ++y) {
    int* m = w.markers.ptr<int>(y);
    const uchar* g = w.grown.ptr(y);
    for (int x = 0; x < cols; ++x) {
      if (!g[x]) m[x] = background;
    }
  }
  if (steps) {
    steps->eroded = w.eroded;
    steps->binary = w.binary;
    steps->opened = w.opened;
    steps->markers.create(rows, cols, CV_8UC3);
    for (int y = 0; y < rows; ++y) {
      const int* m = w.markers.ptr<int>(y);
      auto* d = steps->markers.ptr<cv::Vec3b>(y);
      for (int x = 0; x < cols; ++x) {
        d[x] = m[x] == background ? cv::Vec3b(64, 64, 64)
               : m[x] > 0         ? colour_of(m[x])
                                  : cv::Vec3b(0, 0, 0);
      }
    }
  }
  // 5. Watershed: the undecided band floods from the seeds and the background along the
  // frame's gray levels; -1 marks where two floods meet.
  const cv::Mat* frame = &colour;
  if (colour.empty()) {
    cv::cvtColor(gray, w.colour, cv::COLOR_GRAY2BGR);
    frame = &w.colour;
  }
  cv::watershed(*frame, w.markers);
  if (steps) {
    steps->watershed.create(rows, cols, CV_8UC3);
    for (int y = 0; y < rows; ++y) {
      const int* m = w.markers.ptr<int>(y);
      auto* d = steps->watershed.ptr<cv::Vec3b>(y);
      for (int x = 0; x < cols; ++x) {
        d[x] = m[x] < 0             ? cv::Vec3b(255, 255, 255)
               : m[x] == background ? cv::Vec3b(64, 64, 64)
                                    : colour_of(m[x]);
      }
    }
  }
  // 6. Area indexing and binding: areas whose floods met (a line between two seed labels)
  // are one candidate; a line between a seed's area and the background is that
  // candidate's contact contour.
  w.parent.resize(n + 2);
  for (int i = 0; i <= n + 1; ++i) w.parent[i] = i;
  w.sums.assign(static_cast<std::size_t>(n + 2) * kSums, 0.0);
  auto neighbours = [&](int y, int x, int* out) {
    int k = 0;
    const int* m = w.markers.ptr<int>(y);
    if (x > 0) out[k++] = m[x - 1];
    if (x + 1 < cols) out[k++] = m[x + 1];
    if (y > 0) out[k++] = w.markers.ptr<int>(y - 1)[x];
    if (y + 1 < rows) out[k++] = w.markers.ptr<int>(y + 1)[x];
    return k;
  };
  int nb[4];
  for (int y = 0; y < rows; ++y) {
    const int* m = w.markers.ptr<int>(y);
    for (int x = 0; x < cols; ++x) {
      if (m[x] != -1) continue;
      int first = 0;
      for (int k = neighbours(y, x, nb) - 1; k >= 0; --k) {
        if (nb[k] < 1 || nb[k] > n) continue;
        if (!first) {
          first = nb[k];
        } else {
          w.parent[root(w.parent, nb[k])] = root(w.parent, first);
        }
      }
    }
  }
  for (int i = 0; i <= n + 1; ++i) root(w.parent, i);  // every label one step from its root
  // Stats per candidate, and its pixels grouped by candidate (a counting sort).
  w.count.assign(n + 2, 0);
  for (int y = 0; y < rows; ++y) {
    const int* m = w.markers.ptr<int>(y);
    const uchar* g = gray.ptr(y);
    for (int x = 0; x < cols; ++x) {
      if (m[x] >= 1 && m[x] <= n) {
        const int r = root(w.parent, m[x]);
        double* sm = &w.sums[static_cast<std::size_t>(r) * kSums];
        sm[kArea] += 1, sm[kAreaGray] += g[x];
        sm[kSx] += x, sm[kSy] += y, sm[kSxx] += double(x) * x, sm[kSxy] += double(x) * y,
            sm[kSyy] += double(y) * y;
        ++w.count[r];
      } else if (m[x] == -1) {
        int k = neighbours(y, x, nb);
        bool touches_background = false;
        for (int j = 0; j < k; ++j) touches_background |= nb[j] == background;
        if (!touches_background) continue;
        int last = 0;
        for (int j = 0; j < k; ++j) {
          if (nb[j] < 1 || nb[j] > n) continue;
          const int r = root(w.parent, nb[j]);
          if (r == last) continue;
          last = r;
          double* sm = &w.sums[static_cast<std::size_t>(r) * kSums];
          sm[kRim] += 1, sm[kRimGray] += g[x];
        }
      }
    }
  }
  const bool profile = s.discriminator == CrackDiscriminator::kProfile;
  if (profile) {
    w.start.assign(n + 3, 0);
    for (int i = 0; i <= n + 1; ++i) w.start[i + 1] = w.start[i] + w.count[i];
    w.order.resize(w.start[n + 2]);
    for (int i = 0; i <= n + 1; ++i) w.count[i] = w.start[i];
    for (int y = 0; y < rows; ++y) {
      const int* m = w.markers.ptr<int>(y);
      for (int x = 0; x < cols; ++x) {
        if (m[x] >= 1 && m[x] <= n) w.order[w.count[root(w.parent, m[x])]++] = y * cols + x;
      }
    }
  }
  // 7. Discrimination: a score and a verdict per candidate (index: its root label), and for
  // the profile test a score per piece (the candidate in one grid square).
  w.scores.assign(n + 2, 0.0f);
  w.verdicts.assign(n + 2, 0);
  w.whole.assign(n + 2, 0.0f);
  w.cell_base.assign(n + 2, -1);
  w.cell_scores.clear();
  const int cell = s.profile_cell;
  const int gw = cell > 0 ? (cols + cell - 1) / cell : 1,
            gh = cell > 0 ? (rows + cell - 1) / cell : 1;
  const int cells = gw * gh;
  auto cell_of = [&](int x, int y) { return (y / cell) * gw + x / cell; };
  for (int r = 1; r <= n; ++r) {
    if (root(w.parent, r) != r) continue;
    const double* sm = &w.sums[static_cast<std::size_t>(r) * kSums];
    if (sm[kArea] <= 0) continue;
    const double area_mean = sm[kAreaGray] / sm[kArea];
    const double rim_mean = sm[kRim] > 0 ? sm[kRimGray] / sm[kRim] : area_mean;
    const double contrast = rim_mean - area_mean;
    if (!profile) {
      w.scores[r] = static_cast<float>(contrast);
      w.verdicts[r] = contrast >= s.mean_threshold;
      continue;
    }
    if (contrast < s.mean_threshold) continue;  // fails (2.3)-(2.4): not a crack either way
    const int* px = w.order.data() + w.start[r];
    const int count = w.start[r + 1] - w.start[r];
    const float whole = static_cast<float>(
        std::max(0.0, dip_wander(gray, px, count, rim_mean, s.profile_step, w.slices)));
    w.whole[r] = w.scores[r] = whole;
    if (cells > 1) {
      // The candidate's piece in each square of the grid, judged alone; a piece too short
      // to judge takes the whole candidate's score.
      w.cell_count.assign(cells + 1, 0);
      for (int i = 0; i < count; ++i) ++w.cell_count[cell_of(px[i] % cols, px[i] / cols) + 1];
      for (int c = 0; c < cells; ++c) w.cell_count[c + 1] += w.cell_count[c];
      w.cell_pixels.resize(count);
      w.cell_fill.assign(w.cell_count.begin(), w.cell_count.end() - 1);
      for (int i = 0; i < count; ++i) {
        w.cell_pixels[w.cell_fill[cell_of(px[i] % cols, px[i] / cols)]++] = px[i];
      }
      w.cell_base[r] = static_cast<int>(w.cell_scores.size());
      w.scores[r] = 0;
      for (int c = 0; c < cells; ++c) {
        const int k = w.cell_count[c + 1] - w.cell_count[c];
        float score = -1;  // the candidate has no pixel there
        if (k > 0) {
          const double d = dip_wander(gray, w.cell_pixels.data() + w.cell_count[c], k, rim_mean,
                                      s.profile_step, w.slices);
          score = d < 0 ? whole : static_cast<float>(d);
          w.scores[r] = std::max(w.scores[r], score);
        }
        w.cell_scores.push_back(score);
      }
    }
    w.verdicts[r] = w.scores[r] >= s.profile_threshold;
  }
  w.candidates = w.accepted = 0;
  for (int r = 1; r <= n; ++r) {
    if (root(w.parent, r) != r || w.sums[static_cast<std::size_t>(r) * kSums + kArea] <= 0)
      continue;
    ++w.candidates;
    w.accepted += w.verdicts[r];
  }
  // Whether the pixel (x, y) of label `l`'s candidate is judged a crack.
  auto crack_at = [&](int l, int x, int y) {
    const int r = root(w.parent, l);
    if (!w.verdicts[r]) return false;
    if (!profile) return true;
    if (w.cell_base[r] < 0) return true;
    const float score = w.cell_scores[w.cell_base[r] + cell_of(x, y)];
    return (score < 0 ? w.whole[r] : score) >= s.profile_threshold;
  };
  // The mask: step 2's pixels in the accepted areas and on the lines inside a candidate
  // (between two of its areas). The areas themselves reach to where the watershed put their
  // rim, wider than the crack; step 2's pixels are what is darker than the surface.
  mask.create(rows, cols, CV_8U);
  const bool want_all = candidates || steps;
  if (want_all) {
    w.seeds.create(rows, cols, CV_8U);  // now: every candidate, for its outer contour
  }
  for (int y = 0; y < rows; ++y) {
    const int* m = w.markers.ptr<int>(y);
    const uchar* dark = w.binary.ptr(y);
    uchar* d = mask.ptr(y);
    uchar* c = want_all ? w.seeds.ptr(y) : nullptr;
    for (int x = 0; x < cols; ++x) {
      bool in = false, accepted = false;
      if (m[x] >= 1 && m[x] <= n) {
        in = true;
        accepted = dark[x] && crack_at(m[x], x, y);
      } else if (m[x] == -1) {
        const int k = neighbours(y, x, nb);
        int seen = 0;
        bool all_accepted = true, background_near = false;
        for (int j = 0; j < k; ++j) {
          if (nb[j] == background) background_near = true;
          if (nb[j] < 1 || nb[j] > n) continue;
          ++seen;
          all_accepted = all_accepted && crack_at(nb[j], x, y);
        }
        in = seen > 0 && !background_near;
        accepted = in && dark[x] && all_accepted;
      }
      d[x] = accepted ? 255 : 0;
      if (c) c[x] = in ? 255 : 0;
    }
  }
  if (!want_all) return;
  // Each candidate's outer contour, with its candidate's score and verdict.
  cv::findContours(w.seeds, w.contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
  auto label_at = [&](cv::Point p) {
    const int l = w.markers.at<int>(p);
    if (l >= 1 && l <= n) return l;
    int k = neighbours(p.y, p.x, nb);
    for (int j = 0; j < k; ++j) {
      if (nb[j] >= 1 && nb[j] <= n) return nb[j];
    }
    return 0;
  };
  if (candidates) {
    candidates->frame_size = gray.size();
    candidates->items.resize(w.contours.size());
    std::size_t kept = 0;
    for (const auto& c : w.contours) {
      const int l = label_at(c[0]);
      if (!l) continue;
      const int r = root(w.parent, l);
      Contour& out = candidates->items[kept++];
      out.points.assign(c.begin(), c.end());
      out.area = cv::contourArea(c);
      out.box = cv::boundingRect(c);
      out.parent = -1;
      out.hole = false;
      out.score = w.scores[r];
      out.accepted = w.verdicts[r] != 0;
    }
    candidates->items.resize(kept);
  }
  if (steps) {
    steps->binding.create(rows, cols, CV_8UC3);
    steps->result.create(rows, cols, CV_8UC3);
    for (int y = 0; y < rows; ++y) {
      const int* m = w.markers.ptr<int>(y);
      const uchar* c = w.seeds.ptr(y);
      const auto* f = frame->ptr<cv::Vec3b>(y);
      auto* b = steps->binding.ptr<cv::Vec3b>(y);
      auto* o = steps->result.ptr<cv::Vec3b>(y);
      for (int x = 0; x < cols; ++x) {
        b[x] = cv::Vec3b(0, 0, 0);
        o[x] = f[x];
        if (c[x]) {
          const int l = label_at({x, y});
          const bool ok = l && crack_at(l, x, y);
          b[x] = colour_of(l ? root(w.parent, l) : 0);
          o[x] = ok ? cv::Vec3b(0, 255, 0) : cv::Vec3b(0, 0, 255);
        } else if (m[x] == -1) {
          b[x] = cv::Vec3b(255, 255, 255);
        }
      }
    }
  }
}

}  // namespace kestrel::vision
