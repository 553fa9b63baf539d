#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/floor_scene.hpp>
#include <kestrel/vision/random.hpp>
#include <kestrel/vision/types.hpp>
#include <memory>
#include <numbers>
#include <opencv2/imgproc.hpp>

namespace {

using kestrel::vision::CapPose;
constexpr double kPi = std::numbers::pi;

// The embedded default input of the cap missions: the AR.Drone's bottom camera (176x144) at a
// set altitude over a textured floor, a cap moving on a path, distractors, noise and lighting
// drift, all from a seed. With `velocity` wired over a back edge the camera flies: the command
// reaches the vehicle's velocity through a first-order lag, which closes the loop.
class SyntheticFloor final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Simulated downward camera over a floor with a moving cap (crown + visor) and dark\n"
        "distractors. mode camera: a frame per tick and the cap's true box (`truth`, one item\n"
        "labelled cap, in frame pixels, present even when the cap is out of view). mode patches:\n"
        "labelled patch_size crops for data sets: `cap` (the cap within patch_jitter_px of the\n"
        "centre, any heading) or `other` (floor, or a distractor near the centre), with `label`.\n"
        "The simulation steps 1/fps per tick whatever the executor's pacing, so runs repeat.\n"
        "World axes: x right, y down on screen; body frame: forward = up in the image. The\n"
        "altitude and heading are fixed: a command's vz and yaw_rate are ignored.\n"
        "  {\"id\": \"camera\", \"type\": \"synthetic_floor\",\n"
        "   \"params\": {\"seed\": 7, \"path\": \"circle\", \"count\": 300},\n"
        "   \"inputs\": {\"velocity\": {\"from\": \"cmd.velocity\", \"back_edge\": true}}}");
    s.input<kestrel::VelocitySetpoint>("velocity")
        .optional()
        .doc("body-frame command; wire it over a back edge to fly the camera");
    s.output<kestrel::Image>("image")
        .encodings_from([](const kestrel::Params& p) {
          return std::vector<std::string>{p.get<std::string>("encoding")};
        })
        .size_from([](const kestrel::Params& p) {
          if (p.get<std::string>("mode") == "patches") {
            return std::pair(p.get<int>("patch_size"), p.get<int>("patch_size"));
          }
          return std::pair(p.get<int>("width"), p.get<int>("height"));
        })
        .doc("a width x height frame, or a patch_size patch; as `encoding` says");
    s.output<kestrel::Detections>("truth").doc("the cap's true box, label 0 \"cap\"");
    s.output<kestrel::vision::Label>("label").doc("patches mode: cap (0) or other (1)");
    s.param("mode", "camera", "frames or labelled patches").choices({"camera", "patches"});
    s.param<std::int64_t>("count", 0, "ticks before end of stream; 0: endless").range(0, 1e12);
    s.param<std::int64_t>("seed", 1, "seed of the floor, the path and the noise").range(0, 1e15);
    s.param<int>("width", 176, "frame width, pixels").range(16, 4096);
    s.param<int>("height", 144, "frame height, pixels").range(16, 4096);
    s.param<double>("altitude_m", 1.0, "camera height above the floor").range(0.2, 20);
    s.param<double>("hfov_deg", 64.0, "horizontal field of view").range(10, 150);
    s.param<double>("fps", 30.0, "simulated frame rate (the time step)").range(1, 1000);
    s.param("path", "circle", "how the cap moves")
        .choices({"circle", "line", "random_walk", "still"});
    s.param<double>("path_size_m", 0.3, "circle radius, half the line, random-walk box half-side")
        .range(0, 5);
    s.param<double>("speed_mps", 0.2, "cap speed along its path").range(0, 5);
    s.param<std::vector<double>>("start_offset_m", {0.0, 0.0},
                                 "camera start relative to the cap, metres (x right, y down)")
        .range(-5, 5);
    s.param<double>("cap_diameter_m", 0.2, "crown diameter").range(0.05, 1);
    s.param<double>("distractors_per_m2", 1.0, "dark objects that are not caps").range(0, 20);
    s.param<double>("noise_sigma", 4.0, "sensor noise, gray levels").range(0, 50);
    s.param<double>("lighting_drift", 0.12, "amplitude of the slow brightness change")
        .range(0, 0.5);
    s.param<double>("lighting_period_s", 20.0, "period of that change").range(0.1, 1e4);
    s.param<double>("response_s", 0.4, "vehicle velocity lag time constant").range(0.001, 10);
    s.param<double>("world_m", 12.0, "side of the square floor").range(1, 50);
    s.param("encoding", "bgr8", "pixel format").choices({"bgr8", "mono8"});
    s.param<int>("patch_size", 70, "patches mode: crop side, pixels").range(8, 512);
    s.param<double>("patch_jitter_px", 12.0, "patches mode: largest offset of the object")
        .range(0, 256);
    s.param<double>("cap_fraction", 0.4, "patches mode: share of cap patches").range(0, 1);
    // A patch holds the cap with a margin (1.35 crown diameters, the visor included).
    s.rule(
        "patches mode: a cap (1.35 x cap_diameter_m, seen from altitude_m with hfov_deg over "
        "width px) fits in patch_size",
        {"patch_size", "cap_diameter_m", "altitude_m", "hfov_deg", "width", "mode"},
        [](const kestrel::Params& p) {
          return p.get<std::string>("mode") != "patches" ||
                 cap_px(p) * 1.35 <= p.get<int>("patch_size");
        });
  }

  void configure(const kestrel::Params& p) override {
    patches_ = p.get<std::string>("mode") == "patches";
    count_ = p.get<std::int64_t>("count");
    seed_ = std::uint64_t(p.get<std::int64_t>("seed"));
    size_ = {p.get<int>("width"), p.get<int>("height")};
    dt_ = 1.0 / p.get<double>("fps");
    path_ = p.get<std::string>("path");
    path_size_ = p.get<double>("path_size_m");
    speed_ = p.get<double>("speed_mps");
    auto offset = p.get<std::vector<double>>("start_offset_m");
    if (offset.size() != 2) {
      throw kestrel::Error(
          kestrel::ErrorCode::kParam,
          "start_offset_m takes [x, y], got " + std::to_string(offset.size()) + " values");
    }
    offset_ = {offset[0], offset[1]};
    noise_ = p.get<double>("noise_sigma");
    drift_ = p.get<double>("lighting_drift");
    drift_period_ = p.get<double>("lighting_period_s");
    response_ = p.get<double>("response_s");
    mono_ = p.get<std::string>("encoding") == "mono8";
    patch_ = p.get<int>("patch_size");
    jitter_ = p.get<double>("patch_jitter_px");
    cap_fraction_ = p.get<double>("cap_fraction");
    scene_.pixels_per_metre = kestrel::vision::floor_pixels_per_metre(
        p.get<double>("altitude_m"), p.get<double>("hfov_deg"), size_.width);
    scene_.world_m = p.get<double>("world_m");
    scene_.distractors_per_m2 = p.get<double>("distractors_per_m2");
    scene_.cap_diameter_m = p.get<double>("cap_diameter_m");
    scene_.seed = seed_;
  }

  void start() override {
    world_ = std::make_unique<kestrel::vision::FloorScene>(scene_);
    rng_ = std::make_unique<kestrel::vision::SplitMix64>(seed_ * 7919 + 3);
    walk_velocity_ = {0, 0};
    cap_ = CapPose{path_start(), 0};
    camera_ = cap_.position + offset_;
    camera_velocity_ = {0, 0};
  }

  void process(kestrel::Context& ctx) override {
    const std::uint64_t n = ctx.header().seq;
    if (count_ > 0 && n >= std::uint64_t(count_)) return ctx.end_of_stream();
    cv::RNG noise(seed_ * 1000003 + n);
    if (patches_) return emit_patch(ctx, noise);

    const double t = n * dt_;
    if (n > 0) step(ctx, t);
    double gain = 1.0 + drift_ * std::sin(2 * kPi * t / drift_period_);
    emit_frame(ctx, camera_, size_, &cap_, gain, noise);
    cv::Rect2f box = world_->cap_box(camera_, size_, cap_);
    emit_truth(ctx, size_, &box);
  }

 private:
  // The crown's diameter in pixels.
  static double cap_px(const kestrel::Params& p) {
    return p.get<double>("cap_diameter_m") *
           kestrel::vision::floor_pixels_per_metre(p.get<double>("altitude_m"),
                                                   p.get<double>("hfov_deg"), p.get<int>("width"));
  }

  // Where the cap is at time t on its path, and its heading (the visor points where it goes).
  cv::Point2d path_start() const {
    if (path_ == "circle") return {path_size_, 0};
    if (path_ == "line") return {-path_size_, 0};
    return {0, 0};
  }

  void step(kestrel::Context& ctx, double t) {
    cv::Point2d before = cap_.position;
    if (path_ == "circle" && path_size_ > 0) {
      double a = speed_ * t / path_size_;
      cap_.position = {path_size_ * std::cos(a), -path_size_ * std::sin(a)};
    } else if (path_ == "line" && path_size_ > 0) {
      // Back and forth along x: a triangle wave over [-size, size].
      double period = 4 * path_size_ / std::max(speed_, 1e-9);
      double phase = std::fmod(t, period) / period;
      double x = phase < 0.5 ? -path_size_ + 4 * path_size_ * phase
                             : 3 * path_size_ - 4 * path_size_ * phase;
      cap_.position = {x, 0};
    } else if (path_ == "random_walk") {
      // A velocity that wanders (Ornstein-Uhlenbeck, 1 s correlation) at about speed_mps,
      // pulled back when the cap leaves the box.
      double sigma = speed_ * std::sqrt(2.0);
      walk_velocity_ += -walk_velocity_ * dt_ +
                        cv::Point2d(rng_->normal(), rng_->normal()) * sigma * std::sqrt(dt_);
      if (std::abs(cap_.position.x) > path_size_) walk_velocity_.x -= cap_.position.x * dt_ * 4;
      if (std::abs(cap_.position.y) > path_size_) walk_velocity_.y -= cap_.position.y * dt_ * 4;
      cap_.position += walk_velocity_ * dt_;
    }
    cv::Point2d moved = cap_.position - before;
    if (std::hypot(moved.x, moved.y) > 1e-9) cap_.heading = std::atan2(-moved.y, moved.x);

    // The vehicle: velocity follows the command through a first-order lag (exact for a
    // command held over the step). Body forward is world -y, body right is world +x.
    cv::Point2d command(0, 0);
    if (auto v = ctx.input<kestrel::VelocitySetpoint>("velocity")) command = {v->vy, -v->vx};
    double a = 1.0 - std::exp(-dt_ / response_);
    camera_velocity_ += (command - camera_velocity_) * a;
    camera_ += camera_velocity_ * dt_;
  }

  // Renders into the port's pooled image, so a steady stream of frames reuses their blocks.
  void emit_frame(kestrel::Context& ctx, cv::Point2d centre, cv::Size size, const CapPose* cap,
                  double gain, cv::RNG& noise) {
    auto image = ctx.reuse<kestrel::Image>("image");
    if (mono_) {
      world_->render(centre, size, cap, gain, noise_, noise, bgr_, work_);
      cv::cvtColor(bgr_, image->mat, cv::COLOR_BGR2GRAY);
      image->encoding = "mono8";
    } else {
      world_->render(centre, size, cap, gain, noise_, noise, image->mat, work_);
      image->encoding = "bgr8";
    }
    ctx.emit("image", std::move(image));
  }

  // The cap's true box, or no item (a patch without the cap).
  void emit_truth(kestrel::Context& ctx, cv::Size size, const cv::Rect2f* box) {
    auto truth = ctx.reuse<kestrel::Detections>("truth");
    truth->frame_size = size;
    truth->items.clear();
    if (box) truth->items.push_back({0, "cap", 1.0f, *box});
    ctx.emit("truth", std::move(truth));
  }

  void emit_patch(kestrel::Context& ctx, cv::RNG& noise) {
    auto& r = *rng_;
    const double ppm = scene_.pixels_per_metre, half = scene_.world_m / 2 - 0.5;
    const double jitter_m = jitter_ / ppm;
    cv::Size size(patch_, patch_);
    bool cap = r.uniform() < cap_fraction_;
    cv::Point2d centre(r.uniform(-half, half), r.uniform(-half, half));
    CapPose pose{centre, r.uniform(0, 2 * kPi)};
    if (cap) {
      // The object's offset from the patch centre: the window a grid check will see.
      centre = pose.position +
               cv::Point2d(r.uniform(-jitter_m, jitter_m), r.uniform(-jitter_m, jitter_m));
    } else if (!world_->distractors().empty() && r.uniform() < 0.6) {
      const auto& d = world_->distractors()[r.below(world_->distractors().size())];
      centre =
          d.position + cv::Point2d(r.uniform(-jitter_m, jitter_m), r.uniform(-jitter_m, jitter_m));
    }
    double gain = 1.0 + drift_ * r.uniform(-1, 1);
    emit_frame(ctx, centre, size, cap ? &pose : nullptr, gain, noise);
    cv::Rect2f box = cap ? world_->cap_box(centre, size, pose) : cv::Rect2f();
    emit_truth(ctx, size, cap ? &box : nullptr);
    ctx.emit("label", kestrel::vision::Label{cap ? 0 : 1, cap ? "cap" : "other"});
  }

  bool patches_ = false, mono_ = false;
  std::int64_t count_ = 0;
  std::uint64_t seed_ = 1;
  cv::Size size_;
  double dt_ = 1.0 / 30, path_size_ = 0.3, speed_ = 0.2, noise_ = 4, drift_ = 0.12;
  double drift_period_ = 20, response_ = 0.4, jitter_ = 15, cap_fraction_ = 0.4;
  int patch_ = 70;
  std::string path_;
  cv::Point2d offset_;
  kestrel::vision::SceneSettings scene_;

  std::unique_ptr<kestrel::vision::FloorScene> world_;
  kestrel::vision::RenderWork work_;  // a source's calls never overlap: members will do
  cv::Mat bgr_;                       // mono8: the frame before conversion
  std::unique_ptr<kestrel::vision::SplitMix64> rng_;
  CapPose cap_;
  cv::Point2d camera_, camera_velocity_, walk_velocity_;
};

}  // namespace

KESTREL_NODE(SyntheticFloor, "synthetic_floor");
