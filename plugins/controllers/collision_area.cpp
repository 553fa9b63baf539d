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
        "blue free area. Objects seen nearer than slow_depth_m are remembered after they\n"
        "leave the view (or the columns with depth), as the two ends of their face in the\n"
        "body frame. Each frame moves them by dead reckoning of this node's own last command\n"
        "(through a first-order lag of response_s, over frame_dt_s or, 0, the capture\n"
        "times) until they are memory_behind_m behind or memory_s old; a new sighting\n"
        "replaces what it overlaps. One wholly to a side, its near edge within guard_m of\n"
        "the drone's flank (half its width plus margin_m), between memory_behind_m behind\n"
        "and slow_depth_m ahead, closes that side: no slide goes that way.\n"
        "Metrics: warnings (frames), free_offset_m, remembered (objects kept),\n"
        "closed_frames (frames a side was closed).\n"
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
    s.param<double>("memory_s", 4.0,
                    "longest an object is remembered unseen (0: only what is seen now)")
        .range(0, 3600);
    s.param<double>("memory_behind_m", 1.0, "an object this far behind is forgotten")
        .range(0, 100);
    s.param<double>("frame_dt_s", 0.0,
                    "time between frames for the dead reckoning; 0: the frames' capture times")
        .range(0, 10);
    s.param<double>("response_s", 0.0,
                    "the vehicle's velocity lag time constant (0: it follows at once)")
        .range(0, 10);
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
    memory_s_ = p.get<double>("memory_s");
    behind_m_ = p.get<double>("memory_behind_m");
    frame_dt_ = p.get<double>("frame_dt_s");
    response_ = p.get<double>("response_s");
  }

  void start() override {
    memory_.clear();
    velocity_ = {};
    last_ = {};
    last_capture_ns_ = -1;
    closed_frames_ = 0;
    warnings_ = 0;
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
    // the matched part of it: the left view's first num_disparities columns have no depth).
    // Remembered where the commands since have taken it, it closes its side while beside the
    // drone, so that no slide takes the drone into what it can no longer see.
    recall(frame_dt(ctx.header().capture_ns));
    remember(*camera);
    const double flank = width_ / 2 + margin_ + guard_m_;
    left_closed_ = right_closed_ = false;
    for (const Remembered& m : memory_) {
      if (m.z_min() > slow_ || m.z_max() < -behind_m_) continue;
      if (m.x_max() <= 0 && -m.x_max() < flank) left_closed_ = true;
      if (m.x_min() >= 0 && m.x_min() < flank) right_closed_ = true;
    }
    if (left_closed_ || right_closed_) ++closed_frames_;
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
    if (left_closed_) command.vy = std::max(command.vy, 0.0);
    if (right_closed_) command.vy = std::min(command.vy, 0.0);
    ctx.metric("warnings", warnings_);
    ctx.metric("free_offset_m", offset);
    ctx.metric("remembered", static_cast<std::int64_t>(memory_.size()));
    ctx.metric("closed_frames", closed_frames_);
    if (ctx.connected("overlay")) draw(ctx, *camera, offset, free);
    last_ = command;
    ctx.emit("velocity", command);
  }

 private:
  // An object seen within slow_depth_m: the two ends of its face, (x right, z forward) in
  // metres in the body frame of the current frame.
  struct Remembered {
    cv::Point2d a, b;
    double age_s = 0;
    double x_min() const { return std::min(a.x, b.x); }
    double x_max() const { return std::max(a.x, b.x); }
    double z_min() const { return std::min(a.y, b.y); }
    double z_max() const { return std::max(a.y, b.y); }
  };
  static constexpr std::size_t kMaxRemembered = 64;
  static constexpr double kMaxStepS = 0.05;  // a longer frame time is moved in such steps

  // The time since the previous frame: frame_dt_s, or the capture times' difference (the
  // first frame or a clock that went back: none). A long gap moves the memory as far as the
  // command held would have taken the vehicle, and ages it: past memory_s it is forgotten.
  double frame_dt(std::int64_t capture_ns) {
    double dt = frame_dt_;
    if (dt <= 0) {
      dt = last_capture_ns_ < 0 ? 0.0 : std::max(0.0, (capture_ns - last_capture_ns_) * 1e-9);
    }
    last_capture_ns_ = capture_ns;
    return dt;
  }
  // Moves the remembered objects by the vehicle's motion over dt, in steps of at most
  // kMaxStepS: its velocity follows the last command through the lag, the body translates
  // by it, then turns by yaw_rate (positive: right, so what was ahead moves left). Forgets
  // what is wholly memory_behind_m behind, or older than memory_s (0: everything, so that
  // only what is seen now counts).
  void recall(double dt) {
    if (memory_s_ <= 0) memory_.clear();
    for (int steps = int(std::ceil(dt / kMaxStepS)), i = 0; i < steps; ++i) {
      const double h = dt / steps;
      const double lag = response_ > 0 ? 1.0 - std::exp(-h / response_) : 1.0;
      velocity_.vx += (last_.vx - velocity_.vx) * lag;
      velocity_.vy += (last_.vy - velocity_.vy) * lag;
      velocity_.yaw_rate += (last_.yaw_rate - velocity_.yaw_rate) * lag;
      const double psi = velocity_.yaw_rate * h, c = std::cos(psi), s = std::sin(psi);
      const cv::Point2d moved(velocity_.vy * h, velocity_.vx * h);
      auto move = [&](cv::Point2d p) {
        p -= moved;
        return cv::Point2d(c * p.x - s * p.y, s * p.x + c * p.y);
      };
      for (Remembered& m : memory_) {
        m.a = move(m.a);
        m.b = move(m.b);
        m.age_s += h;
      }
    }
    std::erase_if(memory_, [&](const Remembered& m) {
      return m.z_max() < -behind_m_ || m.age_s > memory_s_;
    });
  }
  // This frame's sightings within slow_depth_m replace what is remembered of the same
  // objects (an entry that overlaps one sideways, within step_m, and in depth, within half a
  // metre); sightings of one frame never replace each other.
  void remember(const kestrel::vision::StereoCamera& c) {
    const std::size_t old = memory_.size();
    for (const DepthObject* o : near_) {
      if (o->depth_m > slow_) continue;
      const double d = o->depth_m;
      memory_.push_back({{(o->box.x - c.principal.x) * d / c.focal_px, d},
                         {(o->box.br().x - c.principal.x) * d / c.focal_px, d}});
    }
    const auto sightings = memory_.begin() + long(old);
    auto seen = [&](const Remembered& m) {
      return std::any_of(sightings, memory_.end(), [&](const Remembered& n) {
        return m.x_min() <= n.x_max() + step_ && n.x_min() <= m.x_max() + step_ &&
               m.z_min() < n.z_max() + 0.5 && n.z_min() < m.z_max() + 0.5;
      });
    };
    const auto kept = std::remove_if(memory_.begin(), sightings, seen);
    memory_.erase(kept, sightings);
    if (memory_.size() > kMaxRemembered) {  // the oldest go first
      std::stable_sort(memory_.begin(), memory_.end(),
                       [](const Remembered& x, const Remembered& y) { return x.age_s < y.age_s; });
      memory_.resize(kMaxRemembered);
    }
  }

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
          if (side < 0 ? left_closed_ : right_closed_) continue;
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
  double guard_m_ = 0.5, memory_s_ = 4, behind_m_ = 1, frame_dt_ = 0, response_ = 0;
  // The obstacle memory and the dead reckoning that moves it.
  std::vector<Remembered> memory_;
  kestrel::VelocitySetpoint velocity_, last_;  // the vehicle's estimated velocity, the last command
  std::int64_t last_capture_ns_ = -1;
  bool left_closed_ = false, right_closed_ = false;
  std::int64_t closed_frames_ = 0;
  // Per call, kept for their capacity.
  std::vector<const DepthObject*> near_;
  std::vector<cv::Rect> areas_;
};

}  // namespace

KESTREL_NODE(CollisionArea, "collision_area");
