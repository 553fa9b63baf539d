#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/stereo.hpp>
#include <kestrel/vision/stereo_scene.hpp>
#include <numbers>
#include <opencv2/imgproc.hpp>

namespace {

using kestrel::vision::StereoCamera;

// Thesis ch. 3.3, Fig 3.15-3.16: the flight controller's roll and pitch "erect" the camera's
// image, so that a stationary landmark's position in the depth map is its position in the
// level (yaw-only) frame. With eq. (3.7), world -> body = R_roll R_pitch R_yaw, a ray b_l in
// the level frame is b = R_roll R_pitch b_l in the body, where the tilted camera saw it.
class Erect final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Erects a frame and / or a depth map by the camera's roll and pitch: the output is\n"
        "what a camera at the same place and yaw but with zero roll and pitch would have\n"
        "seen. Camera axes: x right, y down, z forward = body y, z, x. For each output pixel\n"
        "(u, v) the level ray b_l = (1, (u - cx) / f, (v - cy) / f) (body-level axes:\n"
        "forward, right, down) is turned by eq. (3.7)'s M = R_roll R_pitch (world_to_body\n"
        "with yaw 0) into the tilted camera's b = M b_l, which falls on its pixel\n"
        "(cx + f b_y / b_x, cy + f b_z / b_x). The image is resampled bilinearly, the depth\n"
        "by the nearest pixel (depths never blend across an edge) and converted to the level\n"
        "camera's z: a point at depth z' on source ray b' = (1, x', y') lies at level z =\n"
        "z' (M^T b')_x; an unknown depth (0 or NaN) stays unknown. Pixels with no source\n"
        "(outside the tilted view, or behind it) are 0. The maps are rebuilt when roll or\n"
        "pitch moved more than rebuild_deg since they were built (0: on any change), or the\n"
        "camera changed. Wire image, depth or both; their size is the camera's. attitude\n"
        "and camera are sync latest (a flight controller's stream is not matched to frames);\n"
        "where the frame's own attitude comes with it (a simulator), wire attitude with\n"
        "\"sync\": \"match\". Until an attitude and a camera have arrived nothing is\n"
        "emitted (metric skipped). Metrics: frames, rebuilds, skipped.\n"
        "  {\"id\": \"erect\", \"type\": \"erect\",\n"
        "   \"inputs\": {\"attitude\": \"fc.attitude\", \"camera\": \"stereo.camera\",\n"
        "              \"depth\": \"depth.depth\"}}");
    s.input<kestrel::Attitude>("attitude")
        .latest()
        .doc("the camera's roll and pitch at the frame (yaw unused), rad");
    s.input<StereoCamera>("camera").latest().doc("rectified focal length and principal point");
    s.input<kestrel::Image>("image").optional().doc("a frame of the camera (any encoding)");
    s.input<kestrel::Depth>("depth").optional().doc("the camera's depth map, z in metres");
    s.output<kestrel::Image>("image").follows("image").doc("the level camera's frame");
    s.output<kestrel::Depth>("depth").doc("the level camera's depth map (its z), 0: unknown");
    s.param<double>("rebuild_deg", 0.0, "attitude change that rebuilds the maps; 0: any")
        .range(0, 10);
  }
  void configure(const kestrel::Params& p) override {
    rebuild_rad_ = p.get<double>("rebuild_deg") * std::numbers::pi / 180.0;
  }
  void process(kestrel::Context& ctx) override {
    auto image = ctx.input<kestrel::Image>("image");
    auto depth = ctx.input<kestrel::Depth>("depth");
    // A node cannot see its wiring before its first call (and the validator refuses one
    // whose wired inputs are all sync latest, as attitude and camera are by default).
    if (!image && !depth) {
      throw kestrel::Error(kestrel::ErrorCode::kGraph,
                           "neither input image nor depth is wired: wire one or both");
    }
    auto att = ctx.input<kestrel::Attitude>("attitude");
    auto cam = ctx.input<StereoCamera>("camera");
    if (!att || !cam) {
      ctx.metric("skipped", ++skipped_);
      return;
    }
    if (cam->focal_px <= 0) {
      throw kestrel::Error(kestrel::ErrorCode::kNode, "the camera's focal_px is not positive");
    }
    const bool want_image = image && ctx.connected("image");
    const bool want_depth = depth && ctx.connected("depth");
    if (want_image) check_size(image->mat, *cam, "image");
    if (want_depth) check_size(depth->metres, *cam, "depth");
    if (want_depth && depth->metres.type() != CV_32FC1) {
      throw kestrel::Error(kestrel::ErrorCode::kNode, "depth is not CV_32F (metres)");
    }
    update(*att, *cam, want_image, want_depth);
    if (want_image) {
      auto out = ctx.reuse<kestrel::Image>("image");  // the same size keeps its block
      cv::remap(image->mat, out->mat, image_xy_, image_frac_, cv::INTER_LINEAR, cv::BORDER_CONSTANT,
                cv::Scalar::all(0));
      out->encoding = image->encoding;
      ctx.emit("image", std::move(out));
    }
    if (want_depth) {
      auto out = ctx.reuse<kestrel::Depth>("depth");
      cv::remap(depth->metres, out->metres, depth_xy_, cv::noArray(), cv::INTER_NEAREST,
                cv::BORDER_CONSTANT, cv::Scalar::all(0));
      cv::multiply(out->metres, depth_scale_, out->metres);
      ctx.emit("depth", std::move(out));
    }
    ctx.metric("frames", ++frames_);
    ctx.metric("rebuilds", rebuilds_);
  }

 private:
  static void check_size(const cv::Mat& m, const StereoCamera& cam, const char* port) {
    if (m.size() != cam.size) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           std::string(port) + " is " + std::to_string(m.cols) + "x" +
                               std::to_string(m.rows) + ", the camera's size " +
                               std::to_string(cam.size.width) + "x" +
                               std::to_string(cam.size.height));
    }
  }

  // Rebuilds the maps that are wanted and stale for this attitude and camera.
  void update(const kestrel::Attitude& att, const StereoCamera& cam, bool want_image,
              bool want_depth) {
    const bool same_camera = cam.size == built_cam_.size && cam.focal_px == built_cam_.focal_px &&
                             cam.principal == built_cam_.principal;
    const bool moved = rebuild_rad_ > 0 ? std::abs(att.roll - built_.roll) > rebuild_rad_ ||
                                              std::abs(att.pitch - built_.pitch) > rebuild_rad_
                                        : att.roll != built_.roll || att.pitch != built_.pitch;
    if (!same_camera || moved) image_ok_ = depth_ok_ = false;
    if ((!want_image || image_ok_) && (!want_depth || depth_ok_)) return;
    if (!image_ok_ && !depth_ok_) {
      built_ = att;
      built_cam_ = cam;
    }
    build(want_image && !image_ok_, want_depth && !depth_ok_);
    image_ok_ = image_ok_ || want_image;
    depth_ok_ = depth_ok_ || want_depth;
    ++rebuilds_;
  }

  // The maps of M = R_roll R_pitch, made directly in remap's fixed-point format (CV_16SC2
  // integer part, CV_16UC1 fraction index), as cv::convertMaps would make them from float
  // maps: no float maps and no conversion pass. b = M b_l is linear in u along a row.
  void build(bool image, bool depth) {
    const StereoCamera& cam = built_cam_;
    const cv::Matx33d m = kestrel::vision::world_to_body(built_.roll, built_.pitch, 0.0);
    const double f = cam.focal_px, cx = cam.principal.x, cy = cam.principal.y;
    const int w = cam.size.width, h = cam.size.height;
    constexpr int kTab = cv::INTER_TAB_SIZE;
    // A pixel wholly outside (two past the edge) takes remap's cheap constant-border path.
    constexpr int kOutside = -2 * kTab;
    if (image) {
      image_xy_.create(cam.size, CV_16SC2);
      image_frac_.create(cam.size, CV_16UC1);
    }
    if (depth) {
      depth_xy_.create(cam.size, CV_16SC2);
      depth_scale_.create(cam.size, CV_32FC1);
    }
    const double inv_f = 1.0 / f;
    const double du[3] = {m(0, 1) * inv_f, m(1, 1) * inv_f, m(2, 1) * inv_f};  // b per pixel
    // (M^T b')_x for the source pixel (iu, iv): s0 + su iu + sv iv.
    const double su = m(1, 0) * inv_f, sv = m(2, 0) * inv_f, s0 = m(0, 0) - su * cx - sv * cy;
    for (int v = 0; v < h; ++v) {
      const double yn = (v - cy) * inv_f;
      double b0[3];  // b at u = 0
      for (int i = 0; i < 3; ++i) b0[i] = m(i, 0) + m(i, 2) * yn - du[i] * cx;
      cv::Vec2s* ixy = image ? image_xy_.ptr<cv::Vec2s>(v) : nullptr;
      std::uint16_t* ifrac = image ? image_frac_.ptr<std::uint16_t>(v) : nullptr;
      cv::Vec2s* dxy = depth ? depth_xy_.ptr<cv::Vec2s>(v) : nullptr;
      float* dscale = depth ? depth_scale_.ptr<float>(v) : nullptr;
      for (int u = 0; u < w; ++u) {
        const double bx = b0[0] + u * du[0], by = b0[1] + u * du[1], bz = b0[2] + u * du[2];
        // Behind the tilted camera (bx <= 0) or off its frame: no source.
        const double k = bx > 1e-9 ? f / bx : 0.0;
        const double us = cx + by * k, vs = cy + bz * k;
        const bool inside = bx > 1e-9 && us > -1 && us < w && vs > -1 && vs < h;
        const int x = inside ? cvRound(us * kTab) : kOutside;
        const int y = inside ? cvRound(vs * kTab) : kOutside;
        if (ixy) {
          ixy[u] = cv::Vec2s(short(x >> cv::INTER_BITS), short(y >> cv::INTER_BITS));
          ifrac[u] = std::uint16_t((y & (kTab - 1)) * kTab + (x & (kTab - 1)));
        }
        if (!dxy) continue;
        const int iu = (x + kTab / 2) >> cv::INTER_BITS, iv = (y + kTab / 2) >> cv::INTER_BITS;
        if (inside && iu >= 0 && iu < w && iv >= 0 && iv < h) {
          dxy[u] = cv::Vec2s(short(iu), short(iv));
          // Level z of the point on the source pixel's own ray (1, x', y'): (M^T b')_x.
          dscale[u] = float(s0 + su * iu + sv * iv);
        } else {
          dxy[u] = cv::Vec2s(short(kOutside / kTab), short(kOutside / kTab));
          dscale[u] = 0.0f;
        }
      }
    }
  }

  double rebuild_rad_ = 0;
  kestrel::Attitude built_;
  StereoCamera built_cam_;
  bool image_ok_ = false, depth_ok_ = false;
  cv::Mat image_xy_, image_frac_;   // source pixel of each output pixel, fixed point
  cv::Mat depth_xy_, depth_scale_;  // nearest source pixel; level z per source z
  std::int64_t frames_ = 0, rebuilds_ = 0, skipped_ = 0;
};

}  // namespace

KESTREL_NODE(Erect, "erect");
