#include <algorithm>
#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/geometry.hpp>
#include <kestrel/vision/stereo.hpp>
#include <opencv2/imgproc.hpp>
#include <vector>

namespace {

using kestrel::vision::kDeg;

using kestrel::vision::DepthObject;

// Thesis §3.2, Fig 3.11-3.13, eq. (3.4)-(3.6): the drone's size drawn in the image at each
// object's depth; where it meets the object there is a collision potential area, and the
// drone steers to a free area beside it.
class CollisionArea final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Collision potential area and the way around it. At an object's depth d the image\n"
        "spans FOV_x[m] = 2 tan(FOV_x / 2) d (eq. 3.4), so the drone is W_drone[px] =\n"
        "W_drone[m] x resolution_x / FOV_x[m] wide there (eq. 3.5; the same for its height).\n"
        "A_drone^d is that box (plus margin_m a side) where the drone will be: centred on\n"
        "the principal point, shifted by any sideways offset tried. An object within\n"
        "warn_depth_m whose box meets A_drone^d (eq. 3.6 not empty) raises a warning. Then\n"
        "the smallest sideways offset (steps of step_m, up to max_offset_m either way) whose\n"
        "boxes meet no such object is the free area (none: the nearer objects only, the\n"
        "horizon shrinking by quarters to slow_depth_m; of two sides as near, the one last\n"
        "taken): vy = lateral_gain x offset (at most\n"
        "max_lateral_mps), and vx slows from slow_depth_m to zero at stop_depth_m. No free\n"
        "area: vx = 0 and the drone turns towards the side with more room. No warning: the\n"
        "`velocity` input passes (unwired: cruise_mps forward). `overlay` (drawn only when\n"
        "wired, over `image`): green drone boxes at overlay_depths_m, red collision areas,\n"
        "blue free area. An object nearer than slow_depth_m wholly to one side, its near\n"
        "edge within guard_m of the drone's flank (half its width plus margin_m), is about\n"
        "to pass beside it out of view: no slide goes that way for guard_frames frames.\n"
        "Metrics: warnings (frames), free_offset_m.\n"
        "  {\"id\": \"avoid\", \"type\": \"collision_area\",\n"
        "   \"inputs\": {\"objects\": \"objects.objects\", \"camera\": \"camera.camera\"},\n"
        "   \"params\": {\"drone_width_m\": 0.6, \"cruise_mps\": 1.0}}");
    s.input<kestrel::vision::DepthObjects>("objects").doc("nearest first (object_depth)");
    s.input<kestrel::vision::StereoCamera>("camera").doc("focal length, principal point");
    s.input<kestrel::VelocitySetpoint>("velocity").optional().doc("the command to guard");
    s.input<kestrel::Image>("image").optional().encodings({"mono8", "bgr8"}).doc(
        "drawn under the overlay");
    s.output<kestrel::VelocitySetpoint>("velocity").doc("the guarded command");
    s.output<kestrel::Image>("overlay").encodings({"bgr8"}).doc("Fig 3.12-3.13");
    s.param<double>("drone_width_m", 0.6, "W_drone of eq. 3.5").range(0.01, 20);
    s.param<double>("drone_height_m", 0.3, "the drone's height").range(0.01, 20);
    s.param<double>("margin_m", 0.2, "added on each side").range(0, 10);
    s.param<double>("warn_depth_m", 4.0, "objects this near can collide").range(0.1, 1000);
    s.param<double>("slow_depth_m", 2.0, "a warning this near slows the drone").range(0, 1000);
    s.param<double>("stop_depth_m", 0.8, "and this near stops it").range(0, 1000);
    s.param<double>("cruise_mps", 1.0, "forward speed without a velocity input").range(0, 20)
        .live();
    s.param<double>("lateral_gain", 1.5, "sideways speed per metre of offset, 1/s")
        .range(0, 100)
        .live();
    s.param<double>("max_lateral_mps", 1.0, "sideways speed limit").range(0, 20).live();
    s.param<double>("max_offset_m", 3.0, "largest sideways offset tried").range(0, 100);
    s.param<double>("step_m", 0.05, "offsets tried apart").range(0.001, 10);
    s.param<double>("turn_rate_deg", 30.0, "turn rate when no offset is free").range(0, 720);
    s.param<double>("guard_m", 0.5, "an object this close to the flank closes that side")
        .range(0, 10);
    s.param<int>("guard_frames", 30, "frames a side stays closed after such an object")
        .range(0, 100000);
    s.param<std::vector<double>>("overlay_depths_m", {1.0, 2.0, 3.0, 4.0},
                                 "depths of the green drone boxes")
        .range(0.01, 1000);
    s.rule("stop_depth_m <= slow_depth_m");
  }

  void configure(const kestrel::Params& p) override {
    width_ = p.get<double>("drone_width_m");
    height_ = p.get<double>("drone_height_m");
    margin_ = p.get<double>("margin_m");
    warn_ = p.get<double>("warn_depth_m");
    slow_ = p.get<double>("slow_depth_m");
    stop_ = p.get<double>("stop_depth_m");
    cruise_ = p.get<double>("cruise_mps");
    gain_ = p.get<double>("lateral_gain");
    max_lateral_ = p.get<double>("max_lateral_mps");
    max_offset_ = p.get<double>("max_offset_m");
    step_ = p.get<double>("step_m");
    turn_ = p.get<double>("turn_rate_deg") * kDeg;
    overlay_depths_ = p.get<std::vector<double>>("overlay_depths_m");
    guard_m_ = p.get<double>("guard_m");
    guard_frames_ = p.get<int>("guard_frames");
  }

  void process(kestrel::Context& ctx) override {
    auto objects = ctx.input<kestrel::vision::DepthObjects>("objects");
    auto camera = ctx.input<kestrel::vision::StereoCamera>("camera");
    kestrel::vision::require_geometry(*camera, ctx.header().seq, false);
    kestrel::VelocitySetpoint command;
    command.vx = cruise_;
    if (auto v = ctx.input<kestrel::VelocitySetpoint>("velocity")) command = *v;

    near_.clear();
    for (const DepthObject& o : objects->items) {
      if (o.depth_m > 0 && o.depth_m <= warn_) near_.push_back(&o);
    }
    // An object this near beside the drone's flank is about to pass out of view (or out of
    // the matched part of it: the left view's first num_disparities columns have no depth):
    // that side stays closed for guard_frames frames, so that no slide takes the drone into
    // what it can no longer see.
    const double flank = width_ / 2 + margin_ + guard_m_;
    for (const DepthObject* o : near_) {
      if (o->depth_m > slow_) continue;
      const double left = (o->box.x - camera->principal.x) * o->depth_m / camera->focal_px;
      const double right = (o->box.br().x - camera->principal.x) * o->depth_m / camera->focal_px;
      if (right <= 0 && -right < flank) left_guard_ = guard_frames_;
      if (left >= 0 && left < flank) right_guard_ = guard_frames_;
    }
    areas_.clear();
    for (const DepthObject* o : near_) {
      cv::Rect area = drone_box(*camera, o->depth_m, 0) & o->box;  // eq. (3.6)
      if (!area.empty()) areas_.push_back(area);
    }
    double offset = 0;
    bool free = true;
    if (!areas_.empty()) {
      ++warnings_;
      free = free_offset(*camera, offset);
      double nearest = warn_;
      for (const DepthObject* o : near_) {
        if (meets(*camera, *o, 0)) nearest = std::min(nearest, o->depth_m);
      }
      const double slow = std::clamp((nearest - stop_) / std::max(slow_ - stop_, 1e-9), 0.0, 1.0);
      command.vx = std::min(command.vx, cruise_) * slow;
      if (free) {
        command.vy = std::clamp(gain_ * offset, -max_lateral_, max_lateral_);
        side_ = offset < 0 ? -1 : 1;
      } else {
        command.vx = 0;
        command.vy = 0;
        command.yaw_rate = room_side(*camera) * turn_;
      }
    }
    if (left_guard_ > 0) command.vy = std::max(command.vy, 0.0);
    if (right_guard_ > 0) command.vy = std::min(command.vy, 0.0);
    left_guard_ = std::max(0, left_guard_ - 1);
    right_guard_ = std::max(0, right_guard_ - 1);
    ctx.metric("warnings", warnings_);
    ctx.metric("free_offset_m", offset);
    if (ctx.connected("overlay")) draw(ctx, *camera, offset, free);
    ctx.emit("velocity", command);
  }

 private:
  // A_drone^d: the drone's box at depth d, shifted `offset` metres sideways (eq. 3.4-3.5:
  // W_px = W_m x resolution_x / (2 tan(FOV_x / 2) d), and 2 tan(FOV_x / 2) = width / f).
  cv::Rect drone_box(const kestrel::vision::StereoCamera& c, double d, double offset) const {
    const double fov_m = 2 * std::tan(c.hfov() / 2) * d;   // eq. (3.4)
    const double px_per_m = c.size.width / fov_m;          // eq. (3.5)
    const double w = (width_ + 2 * margin_) * px_per_m, h = (height_ + 2 * margin_) * px_per_m;
    const double u = c.principal.x + offset * px_per_m, v = c.principal.y;
    return cv::Rect(cv::Point(int(std::floor(u - w / 2)), int(std::floor(v - h / 2))),
                    cv::Point(int(std::ceil(u + w / 2)), int(std::ceil(v + h / 2))));
  }
  bool meets(const kestrel::vision::StereoCamera& c, const DepthObject& o, double offset) const {
    return !(drone_box(c, o.depth_m, offset) & o.box).empty();
  }
  bool clear(const kestrel::vision::StereoCamera& c, double offset, double horizon) const {
    for (const DepthObject* o : near_) {
      if (o->depth_m <= horizon && meets(c, *o, offset)) return false;
    }
    return true;
  }
  // The smallest free offset; of two as small, the one on the side the drone last went (right
  // at first), so that it does not dither between them. Where no offset is free of every
  // object within warn_depth_m (a dense field: each one blocks some offsets), the horizon
  // shrinks by quarters down to slow_depth_m: get past the near ones first.
  bool free_offset(const kestrel::vision::StereoCamera& c, double& offset) const {
    for (double horizon = warn_; horizon >= std::min(slow_, warn_) - 1e-9; horizon -= warn_ / 4) {
      for (double k = step_; k <= max_offset_ + 1e-9; k += step_) {
        for (double side : {side_, -side_}) {
          if ((side < 0 ? left_guard_ : right_guard_) > 0) continue;
          if (clear(c, side * k, horizon)) {
            offset = side * k;
            return true;
          }
        }
      }
    }
    return false;
  }
  // +1 (right) or -1: the half of the image with fewer near object pixels.
  double room_side(const kestrel::vision::StereoCamera& c) const {
    double left = 0, right = 0;
    for (const DepthObject* o : near_) {
      const double centre = o->box.x + o->box.width / 2.0;
      (centre < c.principal.x ? left : right) += o->box.area();
    }
    return right <= left ? 1.0 : -1.0;
  }

  void draw(kestrel::Context& ctx, const kestrel::vision::StereoCamera& c, double offset,
            bool free) {
    auto out = ctx.reuse<kestrel::Image>("overlay");
    auto image = ctx.input<kestrel::Image>("image");
    if (image && image->mat.channels() == 1) {
      cv::cvtColor(image->mat, out->mat, cv::COLOR_GRAY2BGR);
    } else if (image) {
      image->mat.copyTo(out->mat);
    } else {
      out->mat.create(c.size, CV_8UC3);
      out->mat.setTo(cv::Scalar::all(0));
    }
    for (double d : overlay_depths_) {
      cv::rectangle(out->mat, drone_box(c, d, 0), {0, 200, 0}, 1);
    }
    for (const cv::Rect& a : areas_) cv::rectangle(out->mat, a, {0, 0, 255}, 2);
    if (!areas_.empty() && free) {
      const double d = near_.empty() ? 2.0 : near_.front()->depth_m;
      cv::rectangle(out->mat, drone_box(c, d, offset), {255, 80, 0}, 2);
    }
    out->encoding = "bgr8";
    ctx.emit("overlay", std::move(out));
  }

  double width_ = 0.6, height_ = 0.3, margin_ = 0.2, warn_ = 4, slow_ = 2, stop_ = 0.8;
  double cruise_ = 1, gain_ = 1.5, max_lateral_ = 1, max_offset_ = 3, step_ = 0.05, turn_ = 0.5;
  std::vector<double> overlay_depths_;
  std::int64_t warnings_ = 0;
  double side_ = 1;  // the side of the last free offset
  double guard_m_ = 0.5;
  int guard_frames_ = 30, left_guard_ = 0, right_guard_ = 0;  // frames a side stays closed
  // Per call, kept for their capacity.
  std::vector<const DepthObject*> near_;
  std::vector<cv::Rect> areas_;
};

}  // namespace

KESTREL_NODE(CollisionArea, "collision_area");
