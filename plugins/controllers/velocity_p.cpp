#include <algorithm>
#include <cmath>
#include <kestrel/plugin.hpp>
#include <numbers>

namespace {

// AR.Drone paper, eq. (7)-(9): the target's pixel offset from the frame centre becomes a
// velocity, smoothed by a proportional controller R = Kp (v_d - v_a).
class VelocityP final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Pixel error to a body-frame velocity command. With c the frame centre and (x, y)\n"
        "the target's centre (the first detection): x_vel = c_y - y and y_vel = -(x - c_x)\n"
        "(eq. 8-9, y_vel pointing left as the AR.Drone's), in metres through the floor's\n"
        "metres per pixel (altitude, field of view). The desired velocity is\n"
        "v_d = gain * error, clamped to max_speed_mps, zero inside deadband_px; the command\n"
        "moves from the actual velocity v_a by R = kp (v_d - v_a) (eq. 7): v = v_a + R, where\n"
        "v_a is the `actual` input when wired, else the last command. No target: the last\n"
        "v_d is held, and after lost_frames frames without one the command is zero (hover).\n"
        "Emits VelocitySetpoint: vx forward = x_vel, vy right = -y_vel.\n"
        "  {\"id\": \"cmd\", \"type\": \"velocity_p\",\n"
        "   \"inputs\": {\"detections\": \"glvq.detections\"}, \"params\": {\"gain\": 3.0}}");
    s.input<kestrel::Detections>("detections").doc("the first item is the target");
    s.input<kestrel::VelocitySetpoint>("actual").optional().latest().doc("measured velocity");
    s.output<kestrel::VelocitySetpoint>("velocity");
    s.param<double>("altitude_m", 1.0, "camera height above the floor").range(0.05, 100);
    s.param<double>("hfov_deg", 64.0, "camera horizontal field of view").range(1, 179);
    // The gains a field engineer tunes in flight; configure only reads params and keeps the
    // controller's state, so a change applies from the next detections on.
    s.param<double>("gain", 3.0, "desired speed per metre of error, 1/s").range(0, 100).live();
    s.param<double>("kp", 0.5, "Kp of eq. (7), per frame").range(0, 1).live();
    s.param<double>("deadband_px", 2.0, "errors this small command nothing").range(0, 1000);
    s.param<double>("max_speed_mps", 0.6, "speed limit of the command").range(0, 20);
    s.param<int>("lost_frames", 15, "frames without a target before hovering").range(1, 100000);
  }
  void configure(const kestrel::Params& p) override {
    altitude_ = p.get<double>("altitude_m");
    hfov_ = p.get<double>("hfov_deg") * std::numbers::pi / 180.0;
    gain_ = p.get<double>("gain");
    kp_ = p.get<double>("kp");
    deadband_ = p.get<double>("deadband_px");
    max_speed_ = p.get<double>("max_speed_mps");
    lost_frames_ = p.get<int>("lost_frames");
  }
  void process(kestrel::Context& ctx) override {
    auto dets = ctx.input<kestrel::Detections>("detections");
    if (!dets->items.empty() && dets->frame_size.width > 0) {
      const auto& b = dets->items.front().box;
      double cx = dets->frame_size.width / 2.0, cy = dets->frame_size.height / 2.0;
      double x_vel = cy - (b.y + b.height / 2.0);    // eq. (8)
      double y_vel = -((b.x + b.width / 2.0) - cx);  // eq. (9)
      double m_per_px = 2.0 * altitude_ * std::tan(hfov_ / 2.0) / dets->frame_size.width;
      if (std::hypot(x_vel, y_vel) <= deadband_) x_vel = y_vel = 0;
      desired_fwd_ = gain_ * x_vel * m_per_px;
      desired_right_ = -gain_ * y_vel * m_per_px;
      double speed = std::hypot(desired_fwd_, desired_right_);
      if (speed > max_speed_) {
        desired_fwd_ *= max_speed_ / speed;
        desired_right_ *= max_speed_ / speed;
      }
      lost_ = 0;
    } else if (++lost_ >= lost_frames_) {
      desired_fwd_ = desired_right_ = 0;
      last_ = {};
      ctx.emit("velocity", last_);
      return;
    }
    kestrel::VelocitySetpoint actual = last_;
    if (auto a = ctx.input<kestrel::VelocitySetpoint>("actual")) actual = *a;
    last_.vx = actual.vx + kp_ * (desired_fwd_ - actual.vx);  // eq. (7)
    last_.vy = actual.vy + kp_ * (desired_right_ - actual.vy);
    ctx.emit("velocity", last_);
  }

 private:
  double altitude_ = 1, hfov_ = 1.1, gain_ = 3, kp_ = 0.5, deadband_ = 2, max_speed_ = 0.6;
  int lost_frames_ = 15, lost_ = 0;
  double desired_fwd_ = 0, desired_right_ = 0;
  kestrel::VelocitySetpoint last_;
};

}  // namespace

KESTREL_NODE(VelocityP, "velocity_p");
