#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/geometry.hpp>
#include <kestrel/vision/scores.hpp>
#include <kestrel/vision/stereo_scene.hpp>
#include <limits>
#include <numbers>

namespace {

using kestrel::vision::kDeg;

// How a simulated stereo flight went, against the simulator's truth: collisions and
// clearance, the yaw setpoint's error (thesis Fig 3.9-3.10), the odometry's error.
class FlightScore final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Scores a flight of synthetic_stereo. collisions: times the drone (a circle of\n"
        "drone_radius_m around the camera) entered an object; min_clearance_m: the least\n"
        "distance from that circle to an object (negative: inside); progress_m: how far it\n"
        "got north of its start. With `pair` (yaw_setpoint's) wired, over the frames from\n"
        "settle_s on where it saw the pair: yaw_error_deg_mean and _std (its delta yaw\n"
        "minus the true one, Fig 3.10), and yaw_converged_s: the time from which the true\n"
        "|delta yaw| stays below converge_deg to the end (-1: never). With `pose` wired\n"
        "(landmark_odometry's): odometry_error_m_mean and _max, the horizontal distance\n"
        "from its position to the true one. Logged when the run ends.\n"
        "  {\"id\": \"score\", \"type\": \"flight_score\",\n"
        "   \"inputs\": {\"truth\": \"camera.truth\"}, \"params\": {\"drone_radius_m\": 0.3}}");
    s.input<kestrel::vision::StereoTruth>("truth").doc("synthetic_stereo's");
    s.input<kestrel::vision::PairYaw>("pair").optional().doc("yaw_setpoint's estimate");
    s.input<kestrel::Pose>("pose").optional().doc("an odometry's estimate, world NED");
    s.param<double>("drone_radius_m", 0.3, "half the drone's width").range(0, 10);
    s.param<double>("settle_s", 0.0, "yaw errors before this time are left out").range(0, 1e6);
    s.param<double>("converge_deg", 3.0, "|delta yaw| that counts as facing the pair")
        .range(0, 90);
  }
  void configure(const kestrel::Params& p) override {
    radius_ = p.get<double>("drone_radius_m");
    settle_ = p.get<double>("settle_s");
    converge_ = p.get<double>("converge_deg") * kDeg;
  }
  void process(kestrel::Context& ctx) override {
    auto truth = ctx.input<kestrel::vision::StereoTruth>("truth");
    const auto& pose = truth->pose;
    if (!frames_++) start_north_ = pose.north;
    const double clearance = truth->clearance_m - radius_;
    if (clearance < 0 && !inside_) {
      ++collisions_;
      char line[160];
      std::snprintf(line, sizeof line,
                    "collision at t = %.2f s: camera at north %.2f, east %.2f m, heading %.1f "
                    "deg, %.2f m into an object",
                    truth->time_s, pose.north, pose.east, pose.yaw / kDeg, -clearance);
      context().log().warn(line);
    }
    inside_ = clearance < 0;
    min_clearance_ = std::min(min_clearance_, clearance);
    progress_ = std::max(progress_, pose.north - start_north_);
    if (std::isfinite(truth->pair_delta_yaw)) {
      if (std::abs(truth->pair_delta_yaw) >= converge_) converged_at_ = -1;
      else if (converged_at_ < 0) converged_at_ = truth->time_s;
      auto pair = ctx.input<kestrel::vision::PairYaw>("pair");
      if (pair && pair->valid && truth->time_s >= settle_) {
        const double e = (pair->delta_yaw - truth->pair_delta_yaw) / kDeg;
        ++yaw_n_;
        yaw_sum_ += e;
        yaw_sq_ += e * e;
      }
    }
    if (auto estimate = ctx.input<kestrel::Pose>("pose")) {
      const double e = std::hypot(estimate->position.x() - pose.north,
                                  estimate->position.y() - pose.east);
      ++odometry_n_;
      odometry_sum_ += e;
      odometry_max_ = std::max(odometry_max_, e);
    }
    kestrel::vision::publish_scores(ctx, metrics());
  }
  void stop() override {
    if (frames_) kestrel::vision::log_scores(context(), metrics());
  }

 private:
  std::array<kestrel::vision::ScoreMetric, 10> metrics() const {
    const double mean = yaw_n_ ? yaw_sum_ / double(yaw_n_) : 0;
    const double var = yaw_n_ > 1 ? (yaw_sq_ - yaw_n_ * mean * mean) / double(yaw_n_ - 1) : 0;
    return {{{"collisions", collisions_},
             {"frames", frames_},
             {"min_clearance_m", frames_ ? min_clearance_ : 0.0},
             {"odometry_error_m_max", odometry_max_},
             {"odometry_error_m_mean", odometry_n_ ? odometry_sum_ / double(odometry_n_) : 0.0},
             {"progress_m", progress_},
             {"yaw_converged_s", converged_at_},
             {"yaw_error_deg_mean", mean},
             {"yaw_error_deg_std", std::sqrt(std::max(var, 0.0))},
             {"yaw_frames", yaw_n_}}};
  }
  double radius_ = 0.3, settle_ = 0, converge_ = 3 * kDeg;
  std::int64_t frames_ = 0, collisions_ = 0, yaw_n_ = 0, odometry_n_ = 0;
  bool inside_ = false;
  double min_clearance_ = std::numeric_limits<double>::infinity(), progress_ = 0;
  double start_north_ = 0, converged_at_ = -1;
  double yaw_sum_ = 0, yaw_sq_ = 0, odometry_sum_ = 0, odometry_max_ = 0;
};

}  // namespace

KESTREL_NODE(FlightScore, "flight_score");
