#include <Eigen/Geometry>
#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/stereo.hpp>
#include <kestrel/vision/stereo_scene.hpp>
#include <limits>
#include <vector>

namespace {

using kestrel::vision::DepthObject;
using kestrel::vision::DepthObjects;

// Thesis ch. 3.3, Fig 3.17: odometry from a stationary landmark. Once the depth map is
// erected (erect), an object's depth and lateral offset are its forward and right distance
// in the level frame; turned by the yaw into the world (eq. 3.7 with roll = pitch = 0), the
// landmark's known position less that offset is where the camera is.
class LandmarkOdometry final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Camera position from a landmark of known position in the objects of an erected\n"
        "depth map (erect -> object_depth). The landmark's offset in the level frame is\n"
        "(forward, right) = (depth_m, x_m); with the yaw psi from `attitude` (0 unwired) the\n"
        "camera is at (north, east) = landmark - R_yaw^T (forward, right), i.e. north =\n"
        "n_L - (cos psi forward - sin psi right), east = e_L - (sin psi forward + cos psi\n"
        "right). Down is not measured (the face may fill the view from top to bottom): the\n"
        "pose's down is the landmark's d. Which object is the landmark: candidates are the\n"
        "objects with depth in (0, max_depth_m] and at least min_pixels pixels; with no\n"
        "estimate yet (first frame, or lost_frames frames unseen) the nearest candidate;\n"
        "after that the candidate nearest to where the last position predicts it (R_yaw\n"
        "(landmark - last position)), if within gate_m. Emits a Pose per frame from the\n"
        "first sighting on (position NED; orientation from the attitude, ZYX, body to\n"
        "world); a frame without the landmark holds the last pose and is counted. Metrics:\n"
        "frames, seen, landmark_seen_fraction, acquired (times it took a landmark afresh).\n"
        "  {\"id\": \"odometry\", \"type\": \"landmark_odometry\",\n"
        "   \"inputs\": {\"objects\": \"objects.objects\", \"attitude\": \"fc.attitude\"},\n"
        "   \"params\": {\"landmark_ned\": [4.7, 0.0, -1.5], \"max_depth_m\": 12}}");
    s.input<DepthObjects>("objects").doc("objects of an erected depth map, nearest first");
    s.input<kestrel::Attitude>("attitude")
        .optional()
        .latest()
        .doc("yaw for the offset, and the pose's orientation");
    s.output<kestrel::Pose>("pose").doc("the camera's position (NED, m) and orientation");
    s.param<std::vector<double>>("landmark_ned", {}, "[north, east, down] of its face centre, m")
        .range(-1e6, 1e6)
        .required();
    s.param<double>("max_depth_m", 10.0, "farthest object taken as the landmark").range(0.1, 1000);
    s.param<int>("min_pixels", 20, "fewest depth pixels of an object taken as it")
        .range(0, 1 << 30);
    s.param<double>("gate_m", 1.0, "largest miss of the predicted landmark position")
        .range(0.01, 1000);
    s.param<int>("lost_frames", 30, "frames unseen before it is taken afresh").range(1, 1 << 30);
  }
  void configure(const kestrel::Params& p) override {
    auto l = p.get<std::vector<double>>("landmark_ned");
    if (l.size() != 3) {
      throw kestrel::Error(
          kestrel::ErrorCode::kParam,
          "landmark_ned takes [north, east, down], got " + std::to_string(l.size()) + " values");
    }
    landmark_ = {l[0], l[1], l[2]};
    max_depth_ = p.get<double>("max_depth_m");
    min_pixels_ = p.get<int>("min_pixels");
    gate_ = p.get<double>("gate_m");
    lost_frames_ = p.get<int>("lost_frames");
  }
  void process(kestrel::Context& ctx) override {
    auto objects = ctx.input<DepthObjects>("objects");
    auto att = ctx.input<kestrel::Attitude>("attitude");
    const double yaw = att ? att->yaw : 0.0;
    // Level frame (forward, right) -> world (north, east): R_yaw^T, eq. (3.7) with yaw only.
    const cv::Matx33d to_world = kestrel::vision::world_to_body(0, 0, yaw).t();
    ++frames_;
    const bool tracking = has_pose_ && unseen_ < lost_frames_;
    cv::Vec3d predicted;  // the landmark in the level frame, from the last position
    if (tracking) predicted = to_world.t() * (landmark_ - position_);
    const DepthObject* best = nullptr;
    double best_score = std::numeric_limits<double>::infinity();
    for (const DepthObject& o : objects->items) {
      if (!(o.depth_m > 0 && o.depth_m <= max_depth_) || o.pixels < min_pixels_) continue;
      // Tracking: the miss from the prediction; taking afresh: the depth (nearest wins).
      double score =
          tracking ? std::hypot(o.depth_m - predicted[0], o.x_m - predicted[1]) : o.depth_m;
      if (tracking && score > gate_) continue;
      if (score < best_score) {
        best_score = score;
        best = &o;
      }
    }
    if (best) {
      if (!tracking) ++acquired_;
      const cv::Vec3d offset = to_world * cv::Vec3d(best->depth_m, best->x_m, 0.0);
      position_ = {landmark_[0] - offset[0], landmark_[1] - offset[1], landmark_[2]};
      has_pose_ = true;
      unseen_ = 0;
      ++seen_;
    } else {
      ++unseen_;
    }
    ctx.metric("frames", frames_);
    ctx.metric("seen", seen_);
    ctx.metric("landmark_seen_fraction", double(seen_) / double(frames_));
    ctx.metric("acquired", acquired_);
    if (!has_pose_) return;  // nothing to hold yet
    kestrel::Pose pose;
    pose.position = {position_[0], position_[1], position_[2]};
    if (att) {
      // Body to world, ZYX: the inverse of eq. (3.7)'s R_roll R_pitch R_yaw.
      pose.orientation = Eigen::AngleAxisd(att->yaw, Eigen::Vector3d::UnitZ()) *
                         Eigen::AngleAxisd(att->pitch, Eigen::Vector3d::UnitY()) *
                         Eigen::AngleAxisd(att->roll, Eigen::Vector3d::UnitX());
    }
    ctx.emit("pose", pose);
  }

 private:
  cv::Vec3d landmark_, position_;
  double max_depth_ = 10, gate_ = 1;
  int min_pixels_ = 20, lost_frames_ = 30, unseen_ = 0;
  bool has_pose_ = false;
  std::int64_t frames_ = 0, seen_ = 0, acquired_ = 0;
};

}  // namespace

KESTREL_NODE(LandmarkOdometry, "landmark_odometry");
