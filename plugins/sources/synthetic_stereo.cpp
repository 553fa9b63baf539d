#include <cmath>
#include <cstdio>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/geometry.hpp>
#include <kestrel/vision/random.hpp>
#include <kestrel/vision/stereo_scene.hpp>
#include <memory>
#include <numbers>
#include <opencv2/imgproc.hpp>

namespace {

using kestrel::vision::CameraPose;
using kestrel::vision::StereoCamera;
using kestrel::vision::kDeg;

// The default input of the stereo missions (thesis ch. 3): a ZED-like rectified pair in a
// hall of poles and boxes, with the true depth and pose, so depth, avoidance, yaw setpoints
// and odometry are scored against the truth. With `velocity` wired over a back edge the
// camera flies; with `attitude` wired it rolls and pitches as that stream says.
class SyntheticStereo final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Simulated rectified stereo camera (ZED VGA: 672x376, 90x58 deg, 0.12 m baseline by\n"
        "default) in a hall of textured poles and boxes standing on a textured floor. layout\n"
        "field: `obstacles` scattered ahead of the start (north); pair: two poles, A 4 m ahead\n"
        "and B 2 m behind it, 0.35 m to the right (they overlap in the image); landmark: one\n"
        "box 5 m ahead. Emits the left and right images, the camera's geometry, the left\n"
        "view's true z-depth and the truth (pose, clearance to the nearest object, the true\n"
        "delta yaw of the pair, the landmark's face centre). The body velocity command\n"
        "(vx forward, vy right, yaw_rate) reaches the vehicle through a first-order lag;\n"
        "without one, `path` moves it. Wired, `attitude` sets roll and pitch (ZYX, eq. 3.7)\n"
        "and paces the frames. The simulation steps 1/fps per frame, so runs repeat.\n"
        "  {\"id\": \"camera\", \"type\": \"synthetic_stereo\",\n"
        "   \"params\": {\"layout\": \"field\", \"seed\": 3, \"count\": 300},\n"
        "   \"inputs\": {\"velocity\": {\"from\": \"avoid.velocity\", \"back_edge\": true}}}");
    s.input<kestrel::VelocitySetpoint>("velocity")
        .optional()
        .doc("body-frame command; wire it over a back edge to fly the camera");
    s.input<kestrel::Attitude>("attitude")
        .optional()
        .doc("roll and pitch of the camera at this frame (yaw is the simulation's)");
    auto size = [](const kestrel::Params& p) {
      return std::pair(p.get<int>("width"), p.get<int>("height"));
    };
    auto encodings = [](const kestrel::Params& p) {
      return std::vector<std::string>{p.get<std::string>("encoding")};
    };
    s.output<kestrel::Image>("left").encodings_from(encodings).size_from(size).doc(
        "left view, rectified");
    s.output<kestrel::Image>("right").encodings_from(encodings).size_from(size).doc(
        "right view, rectified (same rows)");
    s.output<kestrel::vision::StereoCamera>("camera").doc("focal, principal point, baseline");
    s.output<kestrel::Depth>("depth_truth").doc("the left view's true z-depth, metres");
    s.output<kestrel::vision::StereoTruth>("truth").doc("pose, clearance, pair and landmark");
    s.param("layout", "field", "what stands in the hall").choices({"field", "pair", "landmark"});
    s.param<std::int64_t>("count", 0, "frames before end of stream; 0: endless").range(0, 1e12);
    s.param<std::int64_t>("seed", 1, "seed of the layout, textures and noise").range(0, 1e15);
    s.param<int>("width", 672, "image width, pixels").range(32, 4096);
    s.param<int>("height", 376, "image height, pixels").range(32, 4096);
    s.param<double>("hfov_deg", 90.0, "horizontal field of view").range(10, 150);
    s.param<double>("baseline_m", 0.12, "distance between the two cameras").range(0.01, 2);
    s.param<double>("fps", 30.0, "simulated frame rate (the time step)").range(1, 1000);
    s.param<double>("height_m", 1.0, "camera height above the floor").range(0.1, 2.5);
    s.param<std::vector<double>>("start_ne", {0.0, 0.0}, "start position [north, east], m")
        .range(-25, 25);
    s.param<double>("start_yaw_deg", 0.0, "start heading, clockwise from north").range(-360, 360);
    s.param<double>("noise_sigma", 2.0, "sensor noise, gray levels").range(0, 50);
    s.param<double>("response_s", 0.3, "vehicle velocity lag time constant").range(0.001, 10);
    s.param<int>("obstacles", 14, "field: how many poles and boxes").range(0, 200);
    s.param<double>("field_start_m", 4.0, "field: nearest obstacle ahead").range(0.5, 50);
    s.param<double>("field_length_m", 30.0, "field: depth of the obstacle band").range(1, 50);
    s.param<double>("field_width_m", 4.0, "field: half width of the band").range(0.5, 25);
    s.param<double>("min_gap_m", 1.4, "field: free space between obstacles").range(0, 10);
    s.param<double>("hall_m", 30.0, "half side of the hall (its walls)").range(5, 100);
    s.param("path", "still", "motion without a velocity command").choices({"still", "sweep"});
    s.param<double>("sweep_m", 1.0, "sweep: amplitude of the side-to-side motion").range(0, 10);
    s.param<double>("sweep_period_s", 8.0, "sweep: its period").range(0.1, 1000);
    s.param("encoding", "mono8", "pixel format").choices({"mono8", "bgr8"});
    s.rule("the start lies inside the hall", {"start_ne", "hall_m"}, [](const kestrel::Params& p) {
      auto start = p.get<std::vector<double>>("start_ne");
      double hall = p.get<double>("hall_m");
      return start.size() == 2 && std::abs(start[0]) < hall - 0.5 &&
             std::abs(start[1]) < hall - 0.5;
    });
  }

  void configure(const kestrel::Params& p) override {
    count_ = p.get<std::int64_t>("count");
    seed_ = std::uint64_t(p.get<std::int64_t>("seed"));
    int width = p.get<int>("width"), height = p.get<int>("height");
    camera_.size = {width, height};
    camera_.focal_px = (width / 2.0) / std::tan(p.get<double>("hfov_deg") * kDeg / 2);
    camera_.principal = {(width - 1) / 2.0, (height - 1) / 2.0};
    camera_.baseline_m = p.get<double>("baseline_m");
    dt_ = 1.0 / p.get<double>("fps");
    height_ = p.get<double>("height_m");
    auto start = p.get<std::vector<double>>("start_ne");
    start_ = {start.at(0), start.at(1)};
    start_yaw_ = p.get<double>("start_yaw_deg") * kDeg;
    noise_ = p.get<double>("noise_sigma");
    response_ = p.get<double>("response_s");
    sweep_ = p.get<std::string>("path") == "sweep";
    sweep_m_ = p.get<double>("sweep_m");
    sweep_period_ = p.get<double>("sweep_period_s");
    bgr_ = p.get<std::string>("encoding") == "bgr8";
    scene_.layout = p.get<std::string>("layout");
    scene_.seed = seed_;
    scene_.half_side_m = p.get<double>("hall_m");
    scene_.obstacles = p.get<int>("obstacles");
    scene_.field_start_m = p.get<double>("field_start_m");
    scene_.field_length_m = p.get<double>("field_length_m");
    scene_.field_width_m = p.get<double>("field_width_m");
    scene_.min_gap_m = p.get<double>("min_gap_m");
    scene_.object_height_m = std::max(3.0, height_ + 1.5);
  }

  void start() override {
    world_ = std::make_unique<kestrel::vision::StereoScene>(scene_);
    for (const auto& o : world_->objects()) {
      char line[160];
      const bool pole = o.shape == kestrel::vision::SceneObject::Shape::kPole;
      std::snprintf(line, sizeof line, "%s at north %.2f, east %.2f m: %s %.2f x %.2f m", pole ? "pole" : "box",
                    o.centre.x, o.centre.y, pole ? "diameter" : "sides",
                    pole ? 2 * o.radius_m : 2 * o.half_m.x, pole ? 2 * o.radius_m : 2 * o.half_m.y);
      context().log().debug(line);
    }
    pose_ = CameraPose{start_.x, start_.y, height_, start_yaw_, 0, 0};
    velocity_ = {};
  }

  void process(kestrel::Context& ctx) override {
    const std::uint64_t n = ctx.header().seq;
    if (count_ > 0 && n >= std::uint64_t(count_)) return ctx.end_of_stream();
    if (n > 0) step(ctx, n * dt_);
    if (auto a = ctx.input<kestrel::Attitude>("attitude")) {
      pose_.roll = a->roll;
      pose_.pitch = a->pitch;
    }
    cv::RNG noise(kestrel::vision::stream_seed(seed_, n, 0x5e4e0));
    auto left = ctx.reuse<kestrel::Image>("left");
    auto right = ctx.reuse<kestrel::Image>("right");
    auto depth = ctx.reuse<kestrel::Depth>("depth_truth");
    render(0, noise, left->mat, &depth->metres);
    render(camera_.baseline_m, noise, right->mat, nullptr);
    left->encoding = right->encoding = bgr_ ? "bgr8" : "mono8";
    ctx.emit("left", std::move(left));
    ctx.emit("right", std::move(right));
    ctx.emit("depth_truth", std::move(depth));
    ctx.emit("camera", camera_);
    ctx.emit("truth", truth(n * dt_));
  }

 private:
  void render(double offset, cv::RNG& noise, cv::Mat& out, cv::Mat* depth) {
    if (!bgr_) return world_->render(pose_, camera_, offset, noise_, noise, out, depth, work_);
    world_->render(pose_, camera_, offset, noise_, noise, gray_, depth, work_);
    cv::cvtColor(gray_, out, cv::COLOR_GRAY2BGR);
  }

  // The vehicle: its body velocity follows the command through a first-order lag (exact for
  // a command held over the step); position and heading integrate it.
  void step(kestrel::Context& ctx, double t) {
    kestrel::VelocitySetpoint command;
    if (auto v = ctx.input<kestrel::VelocitySetpoint>("velocity")) command = *v;
    double a = 1.0 - std::exp(-dt_ / response_);
    velocity_.vx += (command.vx - velocity_.vx) * a;
    velocity_.vy += (command.vy - velocity_.vy) * a;
    velocity_.yaw_rate += (command.yaw_rate - velocity_.yaw_rate) * a;
    double c = std::cos(pose_.yaw), s = std::sin(pose_.yaw);
    pose_.north += (velocity_.vx * c - velocity_.vy * s) * dt_;
    pose_.east += (velocity_.vx * s + velocity_.vy * c) * dt_;
    pose_.yaw += velocity_.yaw_rate * dt_;
    if (sweep_) {
      double e = sweep_m_ * std::sin(2 * std::numbers::pi * t / sweep_period_);
      double before = sweep_m_ * std::sin(2 * std::numbers::pi * (t - dt_) / sweep_period_);
      pose_.north += -(e - before) * s;
      pose_.east += (e - before) * c;
    }
  }

  kestrel::vision::StereoTruth truth(double time) const {
    kestrel::vision::StereoTruth t;
    t.time_s = time;
    t.pose = pose_;
    t.clearance_m = world_->clearance({pose_.north, pose_.east});
    const auto& objects = world_->objects();
    if (scene_.layout == "pair" && objects.size() >= 2) {
      // A and B in the level camera frame: x right, z forward; left to right, as the image
      // sees them. The line from the left one to the right one makes alpha with the image's
      // x axis; turning by -alpha puts them side by side.
      double c = std::cos(pose_.yaw), s = std::sin(pose_.yaw);
      auto in_camera = [&](const kestrel::vision::SceneObject& o) {
        double n = o.centre.x - pose_.north, e = o.centre.y - pose_.east;
        return cv::Point2d(-s * n + c * e, c * n + s * e);
      };
      cv::Point2d a = in_camera(objects[0]), b = in_camera(objects[1]);
      if (a.x > b.x) std::swap(a, b);
      t.pair_delta_yaw = -std::atan2(b.y - a.y, b.x - a.x);
    }
    if (scene_.layout == "landmark" && !objects.empty()) {
      const auto& box = objects.front();
      t.landmark = {box.centre.x - box.half_m.x, box.centre.y, -box.height_m / 2};
    }
    return t;
  }

  std::int64_t count_ = 0;
  std::uint64_t seed_ = 1;
  StereoCamera camera_;
  double dt_ = 1.0 / 30, height_ = 1, start_yaw_ = 0, noise_ = 2, response_ = 0.3;
  double sweep_m_ = 1, sweep_period_ = 8;
  bool sweep_ = false, bgr_ = false;
  cv::Point2d start_;
  kestrel::vision::StereoSceneSettings scene_;

  std::unique_ptr<kestrel::vision::StereoScene> world_;
  kestrel::vision::StereoRenderWork work_;  // a source's calls never overlap: members will do
  cv::Mat gray_;                            // bgr8: a view before conversion
  CameraPose pose_;
  kestrel::VelocitySetpoint velocity_;
};

}  // namespace

KESTREL_NODE(SyntheticStereo, "synthetic_stereo");
