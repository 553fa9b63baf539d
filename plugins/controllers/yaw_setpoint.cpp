#include <algorithm>
#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/geometry.hpp>
#include <kestrel/vision/stereo.hpp>
#include <numbers>

namespace {

using kestrel::vision::kDeg;

// Thesis §3.1, Fig 3.7-3.8, eq. (3.1)-(3.3): two objects that overlap in the image are told
// apart by depth, and the drone turns (and slides, to keep them in view) until it sees them
// side by side.
class YawSetpoint final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Yaw setpoint from two objects A and B (the two nearest, left and right as the\n"
        "image has them). With X the lateral offset and Z the depth of each: x_AB = X_B -\n"
        "X_A, d_AB = the distance between them, and delta yaw = acos(x_AB / d_AB) (eq. 3.1),\n"
        "turning towards the nearer one (computed as atan2 of the depth difference over\n"
        "x_AB, which is the same angle and well conditioned near 0). The command: yaw rate\n"
        "w_z = gain x delta yaw, at most max_yaw_rate_deg; r = a + sqrt(d_AB^2 + x_AB^2) / 2\n"
        "(eq. 3.2, a the nearer object's depth unless a_m is set) and v_by = r w_z (eq. 3.3),\n"
        "sliding the other way so that the pair stays ahead: the drone orbits it. At most\n"
        "max_speed_mps sideways. Fewer than two objects: the last command is held for\n"
        "lost_frames frames, then zero. Also emits the pair's numbers (`pair`).\n"
        "  {\"id\": \"yaw\", \"type\": \"yaw_setpoint\",\n"
        "   \"inputs\": {\"objects\": \"objects.objects\"}, \"params\": {\"gain\": 2.5}}");
    s.input<kestrel::vision::DepthObjects>("objects").doc("nearest first (object_depth)");
    s.output<kestrel::VelocitySetpoint>("velocity").doc("vy and yaw_rate; vx, vz zero");
    s.output<kestrel::vision::PairYaw>("pair").doc("delta yaw, d_AB, x_AB, r");
    s.param<double>("gain", 2.5, "yaw rate per radian of delta yaw, 1/s").range(0, 100).live();
    s.param<double>("max_yaw_rate_deg", 45.0, "yaw rate limit, deg/s").range(0, 720).live();
    s.param<double>("max_speed_mps", 4.0, "sideways speed limit").range(0, 20).live();
    s.param<double>("a_m", -1.0, "a of eq. 3.2, m; negative: the nearer object's depth")
        .range(-1, 1000);
    s.param<double>("max_depth_m", 10.0, "farther objects are not a pair").range(0.1, 1000);
    s.param<int>("lost_frames", 10, "frames without a pair before stopping").range(1, 100000);
  }
  void configure(const kestrel::Params& p) override {
    gain_ = p.get<double>("gain");
    max_rate_ = p.get<double>("max_yaw_rate_deg") * kDeg;
    max_speed_ = p.get<double>("max_speed_mps");
    a_ = p.get<double>("a_m");
    max_depth_ = p.get<double>("max_depth_m");
    lost_frames_ = p.get<int>("lost_frames");
  }
  void process(kestrel::Context& ctx) override {
    auto objects = ctx.input<kestrel::vision::DepthObjects>("objects");
    kestrel::vision::PairYaw pair;
    const auto& items = objects->items;
    if (items.size() >= 2 && items[1].depth_m <= max_depth_) {
      const auto *a = &items[0], *b = &items[1];
      if (a->x_m > b->x_m) std::swap(a, b);
      pair.valid = true;
      pair.x_ab = b->x_m - a->x_m;
      const double dz = b->depth_m - a->depth_m;
      pair.d_ab = std::hypot(pair.x_ab, dz);
      pair.delta_yaw = -std::atan2(dz, pair.x_ab);  // eq. (3.1), signed
      const double a_m = a_ >= 0 ? a_ : std::min(a->depth_m, b->depth_m);
      pair.radius_m = a_m + std::sqrt(pair.d_ab * pair.d_ab + pair.x_ab * pair.x_ab) / 2;  // (3.2)
      const double w = std::clamp(gain_ * pair.delta_yaw, -max_rate_, max_rate_);
      last_ = {};
      last_.yaw_rate = w;
      last_.vy = std::clamp(-pair.radius_m * w, -max_speed_, max_speed_);  // eq. (3.3)
      lost_ = 0;
    } else if (++lost_ >= lost_frames_) {
      last_ = {};
    }
    ctx.metric("delta_yaw_deg", pair.valid ? pair.delta_yaw / kDeg : 0.0);
    ctx.emit("velocity", last_);
    ctx.emit("pair", pair);
  }

 private:
  double gain_ = 2.5, max_rate_ = 0.785, max_speed_ = 4, a_ = -1, max_depth_ = 10;
  int lost_frames_ = 10, lost_ = 0;
  kestrel::VelocitySetpoint last_;
};

}  // namespace

KESTREL_NODE(YawSetpoint, "yaw_setpoint");
