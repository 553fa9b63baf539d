#include <algorithm>
#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/geometry.hpp>
#include <kestrel/vision/random.hpp>
#include <kestrel/vision/stereo.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

namespace {

using kestrel::vision::SplitMix64;
using kestrel::vision::stream_seed;

// Each view is rendered at kSuper times the resolution and box-filtered down: the board's
// edges are then area-sampled, as a real sensor sees them, and the corners a detector finds
// are unbiased to a few hundredths of a pixel.
constexpr int kSuper = 4;
// Texture pixels per board square (the board is drawn once, then warped into each view).
constexpr int kTexturePx = 64;
// Tries to place the board before giving up on a frame.
constexpr int kPoseTries = 1000;
using kestrel::vision::kDeg;

// What a stereo calibration needs to be tested on: a chessboard at random poses in front of
// a stereo rig whose geometry is known exactly, the pair of views of each pose.
class SyntheticChessboard final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Simulated stereo rig looking at a chessboard held at random poses.\n"
        "Two pinhole cameras of focal_px (principal point at the image centre, radial\n"
        "distortion k1), the right one baseline_m to the right of the left one and turned by\n"
        "right_rotation_deg (a rotation vector, left to right). Each tick places the board\n"
        "(board = inner corners [cols, rows], squares of square_m, a white margin of one\n"
        "square) at a distance in distance_m, tilted up to tilt_deg, wholly inside both\n"
        "views, and renders both views (area-sampled edges, Gaussian noise). `truth` is the\n"
        "rig's true geometry: both cameras' focal length and principal point, the baseline.\n"
        "In the calibration file's terms: K1 = K2, D1 = D2 = [k1, 0, 0, 0, 0], R from\n"
        "right_rotation_deg, T = -R [baseline_m, 0, 0]. The same seed gives the same frames.\n"
        "  {\"id\": \"rig\", \"type\": \"synthetic_chessboard\",\n"
        "   \"params\": {\"count\": 20, \"seed\": 3, \"baseline_m\": 0.12, \"focal_px\": 350}}");
    auto image = [](kestrel::PortSpec& p) -> kestrel::PortSpec& {
      return p
          .encodings_from([](const kestrel::Params& p) {
            return std::vector<std::string>{p.get<std::string>("encoding")};
          })
          .size_from([](const kestrel::Params& p) {
            return std::pair(p.get<int>("width"), p.get<int>("height"));
          });
    };
    image(s.output<kestrel::Image>("left")).doc("the left camera's view, width x height");
    image(s.output<kestrel::Image>("right")).doc("the right camera's view, width x height");
    s.output<kestrel::vision::StereoCamera>("truth").doc(
        "the rig: focal_px, principal point, baseline_m, image size (unrectified)");
    s.param<std::int64_t>("count", 20, "pairs before end of stream; 0: endless").range(0, 1e12);
    s.param<std::int64_t>("seed", 1, "seed of the poses and the noise").range(0, 1e15);
    s.param<int>("width", 672, "image width, pixels").range(64, 4096);
    s.param<int>("height", 376, "image height, pixels").range(64, 4096);
    s.param<double>("focal_px", 350, "focal length of both cameras, pixels").range(20, 20000);
    s.param<double>("baseline_m", 0.12, "distance between the optical centres").range(0.005, 5);
    s.param<std::vector<double>>("right_rotation_deg", {0.0, 0.0, 0.0},
                                 "rotation of the right camera, a rotation vector in degrees")
        .range(-10, 10);
    s.param<double>("k1", 0.0, "radial distortion of both cameras").range(-0.5, 0.5);
    s.param<std::vector<double>>("board", {9.0, 6.0}, "inner corners [cols, rows]").range(2, 40);
    s.param<double>("square_m", 0.05, "side of a board square, metres").range(0.001, 1);
    s.param<std::vector<double>>("distance_m", {0.6, 1.3},
                                 "[nearest, farthest] distance of the board's centre")
        .range(0.01, 1000);
    s.param<double>("tilt_deg", 30, "largest tilt of the board about each image axis").range(0, 60);
    s.param<double>("noise_sigma", 2.0, "sensor noise, gray levels").range(0, 50);
    s.param("encoding", "bgr8", "pixel format").choices({"bgr8", "mono8"});
  }

  void configure(const kestrel::Params& p) override {
    count_ = p.get<std::int64_t>("count");
    seed_ = std::uint64_t(p.get<std::int64_t>("seed"));
    size_ = {p.get<int>("width"), p.get<int>("height")};
    focal_ = p.get<double>("focal_px");
    baseline_ = p.get<double>("baseline_m");
    k1_ = p.get<double>("k1");
    square_ = p.get<double>("square_m");
    tilt_ = p.get<double>("tilt_deg") * kDeg;
    noise_ = p.get<double>("noise_sigma");
    mono_ = p.get<std::string>("encoding") == "mono8";
    auto rot = list(p, "right_rotation_deg", 3);
    auto board = list(p, "board", 2);
    auto dist = list(p, "distance_m", 2);
    if (board[0] != std::floor(board[0]) || board[1] != std::floor(board[1])) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, "board takes whole numbers of corners");
    }
    board_ = {int(board[0]), int(board[1])};
    if (!(dist[0] <= dist[1])) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           "distance_m is [nearest, farthest]: nearest must not be farther");
    }
    near_ = dist[0];
    far_ = dist[1];
    cv::Rodrigues(cv::Vec3d(rot[0], rot[1], rot[2]) * kDeg, rig_r_);
    rig_t_ = -(rig_r_ * cv::Vec3d(baseline_, 0, 0));
    // Pixel centres at integers: the centre of the image is ((w - 1) / 2, (h - 1) / 2).
    k_ = {focal_, 0, (size_.width - 1) / 2.0, 0, focal_, (size_.height - 1) / 2.0, 0, 0, 1};
  }

  void start() override {
    // The board with its margin: (cols + 1) x (rows + 1) squares, black where i + j is even
    // (the first inner corner is at texture pixel 2 squares in), one white square around.
    const int tw = (board_.width + 3) * kTexturePx, th = (board_.height + 3) * kTexturePx;
    texture_.create(th, tw, CV_8U);
    for (int y = 0; y < th; ++y) {
      auto* row = texture_.ptr<unsigned char>(y);
      const int i = y / kTexturePx;
      for (int x = 0; x < tw; ++x) {
        const int j = x / kTexturePx;
        const bool margin = i == 0 || j == 0 || i == board_.height + 2 || j == board_.width + 2;
        row[x] = !margin && (i + j) % 2 == 0 ? kBlack : kWhite;
      }
    }
    // Texture pixel u at board x = ((u + 0.5) / kTexturePx - 2) square_m (centres at
    // integers, edges between them).
    const double a = square_ / kTexturePx, b = 0.5 * a - 2 * square_;
    texture_to_board_ = {a, 0, b, 0, a, b, 0, 0, 1};
    // The supersampled view: its pixel U covers pixels [U, U + 1) of a kSuper times finer
    // grid whose centres map to final pixel (U - (kSuper - 1) / 2) / kSuper.
    const double o = (kSuper - 1) / 2.0;
    k_super_ = {kSuper * focal_,
                0,
                kSuper * k_(0, 2) + o,
                0,
                kSuper * focal_,
                kSuper * k_(1, 2) + o,
                0,
                0,
                1};
    if (k1_ != 0) {
      // Where each pixel of the distorted view lies in the ideal one: the ideal point that
      // distorts onto it (OpenCV's model, solved by undistortPoints' iteration).
      std::vector<cv::Point2f> pixels;
      pixels.reserve(std::size_t(size_.area()));
      for (int y = 0; y < size_.height; ++y) {
        for (int x = 0; x < size_.width; ++x) pixels.emplace_back(float(x), float(y));
      }
      std::vector<cv::Point2f> ideal;
      cv::undistortPoints(
          pixels, ideal, k_, distortion(), cv::noArray(), k_,
          cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 50, 1e-9));
      distort_map_ = cv::Mat(size_, CV_32FC2, ideal.data()).clone();
    }
  }

  void process(kestrel::Context& ctx) override {
    const std::uint64_t n = ctx.header().seq;
    if (count_ > 0 && n >= std::uint64_t(count_)) return ctx.end_of_stream();
    SplitMix64 r(stream_seed(seed_, n, 1));
    cv::Matx33d rot;
    cv::Vec3d t;
    if (!place_board(r, rot, t)) {
      throw kestrel::Error(
          kestrel::ErrorCode::kParam,
          "frame " + std::to_string(n) + ": no pose in " + std::to_string(kPoseTries) +
              " tries put the board (" + std::to_string((board_.width + 3) * square_) + " x " +
              std::to_string((board_.height + 3) * square_) + " m with its margin) wholly in " +
              "both views at distance_m [" + std::to_string(near_) + ", " + std::to_string(far_) +
              "]: move it farther, or make it smaller");
    }
    cv::RNG noise(stream_seed(seed_, n, 2));
    render(ctx, "left", rot, t, noise);
    render(ctx, "right", rig_r_ * rot, rig_r_ * t + rig_t_, noise);
    kestrel::vision::StereoCamera truth;
    truth.focal_px = focal_;
    truth.principal = {k_(0, 2), k_(1, 2)};
    truth.baseline_m = baseline_;
    truth.size = size_;
    ctx.emit("truth", truth);
  }

 private:
  static constexpr unsigned char kBlack = 30, kWhite = 225, kBackground = 120;

  static std::vector<double> list(const kestrel::Params& p, const char* name, std::size_t n) {
    auto v = p.get<std::vector<double>>(name);
    if (v.size() != n) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, std::string(name) + " takes " +
                                                           std::to_string(n) + " values, got " +
                                                           std::to_string(v.size()));
    }
    return v;
  }
  cv::Mat distortion() const { return (cv::Mat_<double>(1, 5) << k1_, 0, 0, 0, 0); }

  // The board's pose in the left camera's frame (x_cam = rot x_board + t): its centre at a
  // depth in [near, far] behind a random image point, tilted about both image axes and
  // turned in its plane, kept only when its outer edge (margin included) lies at least
  // 4 px inside both views.
  bool place_board(SplitMix64& r, cv::Matx33d& rot, cv::Vec3d& t) const {
    const cv::Vec3d centre_b((board_.width - 1) * square_ / 2, (board_.height - 1) * square_ / 2,
                             0);
    const double x0 = -2 * square_, y0 = -2 * square_;
    const double x1 = (board_.width + 1) * square_, y1 = (board_.height + 1) * square_;
    const std::vector<cv::Point3d> outline = {{x0, y0, 0}, {x1, y0, 0}, {x1, y1, 0}, {x0, y1, 0}};
    for (int attempt = 0; attempt < kPoseTries; ++attempt) {
      const double z = r.uniform(near_, far_);
      cv::Matx33d rx, ry, rz;
      cv::Rodrigues(cv::Vec3d(r.uniform(-tilt_, tilt_), 0, 0), rx);
      cv::Rodrigues(cv::Vec3d(0, r.uniform(-tilt_, tilt_), 0), ry);
      cv::Rodrigues(cv::Vec3d(0, 0, r.uniform(-0.35, 0.35)), rz);
      rot = rz * ry * rx;
      const double u = r.uniform(0, size_.width), v = r.uniform(0, size_.height);
      const cv::Vec3d centre((u - k_(0, 2)) * z / focal_, (v - k_(1, 2)) * z / focal_, z);
      t = centre - rot * centre_b;
      if (inside(outline, rot, t) && inside(outline, rig_r_ * rot, rig_r_ * t + rig_t_)) {
        return true;
      }
    }
    return false;
  }
  bool inside(const std::vector<cv::Point3d>& outline, const cv::Matx33d& rot,
              const cv::Vec3d& t) const {
    for (const auto& p : outline) {
      if ((rot * cv::Vec3d(p.x, p.y, p.z) + t)[2] <= 0.01) return false;
    }
    std::vector<cv::Point2d> px;
    cv::Vec3d rvec;
    cv::Rodrigues(rot, rvec);
    cv::projectPoints(outline, rvec, t, k_, distortion(), px);
    const double m = 4;
    for (const auto& q : px) {
      if (q.x < m || q.y < m || q.x > size_.width - 1 - m || q.y > size_.height - 1 - m) {
        return false;
      }
    }
    return true;
  }

  // One view of the board at pose (rot, t) in this camera's frame, into the port's pooled
  // image.
  void render(kestrel::Context& ctx, const char* port, const cv::Matx33d& rot, const cv::Vec3d& t,
              cv::RNG& noise) {
    // Homography of the plane z = 0: texture pixel -> board metres -> supersampled pixel.
    const cv::Matx33d rt(rot(0, 0), rot(0, 1), t[0], rot(1, 0), rot(1, 1), t[1], rot(2, 0),
                         rot(2, 1), t[2]);
    const cv::Matx33d h = k_super_ * rt * texture_to_board_;
    // Only the board's bounding box is warped and filtered (a fraction of the frame), on
    // whole kSuper x kSuper blocks so that the box filter sees the same blocks as a full
    // frame would; the rest is background.
    std::vector<cv::Point2f> outline = {{-0.5f, -0.5f},
                                        {texture_.cols - 0.5f, -0.5f},
                                        {texture_.cols - 0.5f, texture_.rows - 0.5f},
                                        {-0.5f, texture_.rows - 0.5f}};
    cv::perspectiveTransform(outline, outline, cv::Matx33f(h));
    cv::Rect box = cv::boundingRect(outline);
    const int x0 = std::max(0, box.x / kSuper - 1), y0 = std::max(0, box.y / kSuper - 1);
    const int x1 = std::min(size_.width, (box.x + box.width) / kSuper + 2);
    const int y1 = std::min(size_.height, (box.y + box.height) / kSuper + 2);
    ideal_.create(size_, CV_8U);
    ideal_.setTo(kBackground);
    if (x1 > x0 && y1 > y0) {
      const cv::Rect roi(x0, y0, x1 - x0, y1 - y0);
      const cv::Matx33d shift(1, 0, -kSuper * x0, 0, 1, -kSuper * y0, 0, 0, 1);
      cv::warpPerspective(texture_, super_, shift * h, roi.size() * kSuper, cv::INTER_LINEAR,
                          cv::BORDER_CONSTANT, cv::Scalar(kBackground));
      cv::Mat part = ideal_(roi);
      cv::resize(super_, part, roi.size(), 0, 0, cv::INTER_AREA);
    }
    cv::Mat* gray = &ideal_;
    if (k1_ != 0) {
      cv::remap(ideal_, distorted_, distort_map_, cv::noArray(), cv::INTER_LINEAR,
                cv::BORDER_CONSTANT, cv::Scalar(kBackground));
      gray = &distorted_;
    }
    if (noise_ > 0) {
      noise_field_.create(size_, CV_16S);
      noise.fill(noise_field_, cv::RNG::NORMAL, 0, noise_);
      cv::add(*gray, noise_field_, *gray, cv::noArray(), CV_8U);
    }
    auto image = ctx.reuse<kestrel::Image>(port);
    if (mono_) {
      gray->copyTo(image->mat);
      image->encoding = "mono8";
    } else {
      cv::cvtColor(*gray, image->mat, cv::COLOR_GRAY2BGR);
      image->encoding = "bgr8";
    }
    ctx.emit(port, std::move(image));
  }

  std::int64_t count_ = 20;
  std::uint64_t seed_ = 1;
  cv::Size size_, board_;
  double focal_ = 350, baseline_ = 0.12, k1_ = 0, square_ = 0.05, tilt_ = 0, noise_ = 2;
  double near_ = 0.6, far_ = 1.3;
  bool mono_ = false;
  cv::Matx33d k_, k_super_, rig_r_, texture_to_board_;
  cv::Vec3d rig_t_;

  cv::Mat texture_, distort_map_;
  cv::Mat super_, ideal_, distorted_, noise_field_;  // a source's calls never overlap
};

}  // namespace

KESTREL_NODE(SyntheticChessboard, "synthetic_chessboard");
