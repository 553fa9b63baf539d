// Thesis ch. 3.3's odometry from a stationary landmark, node by node on the single-node
// harness: the attitude source (a CSV log, or synthetic), erect (roll and pitch undone from a
// frame and a depth map) and landmark_odometry (the camera's position from the landmark).
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <ctime>
#include <filesystem>
#include <fstream>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/stereo.hpp>
#include <kestrel/vision/stereo_scene.hpp>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;
namespace fs = std::filesystem;
namespace kv = kestrel::vision;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

fs::path write(const fs::path& file, const std::string& text) {
  std::ofstream(file) << text;
  return file;
}

// The message of what `h.process()` throws; "" if nothing.
std::string process_error(Harness& h) {
  try {
    h.process();
  } catch (const kestrel::Error& e) {
    return e.what();
  }
  return "";
}

std::vector<kestrel::Attitude> run(Harness& h, int ticks) {
  for (int i = 0; i < ticks && !h.ended(); ++i) h.process();
  std::vector<kestrel::Attitude> out;
  for (const auto& a : h.outputs<kestrel::Attitude>("attitude")) out.push_back(*a);
  return out;
}

TEST(AttitudeCsv, OneRowPerTickDegreesToRadiansYawWrapped) {
  fs::path d = kestrel::test::scratch_dir("attitude_csv");
  fs::path log = write(d / "att.csv",
                       "# a flight log\n"
                       "time, roll, pitch, yaw, alt\n"
                       "0.00, 10, -5, 90, 1.0\n"
                       "\n"
                       "0.10, 20.5, 0, 180, 1.1\n"
                       "0.20, -30, 4.5, 270, 1.2\n");
  Harness h("attitude", {{"mode", "csv"}, {"path", log.string()}});
  auto a = run(h, 10);
  EXPECT_TRUE(h.ended());
  ASSERT_EQ(a.size(), 3u);
  EXPECT_NEAR(a[0].roll, 10 * kDeg, 1e-12);
  EXPECT_NEAR(a[0].pitch, -5 * kDeg, 1e-12);
  EXPECT_NEAR(a[0].yaw, 90 * kDeg, 1e-12);
  EXPECT_NEAR(a[1].roll, 20.5 * kDeg, 1e-12);
  EXPECT_NEAR(std::abs(a[1].yaw), 180 * kDeg, 1e-12);
  EXPECT_NEAR(a[2].roll, -30 * kDeg, 1e-12);
  EXPECT_NEAR(a[2].pitch, 4.5 * kDeg, 1e-12);
  EXPECT_NEAR(a[2].yaw, -90 * kDeg, 1e-12);  // 270 deg, wrapped into (-180, 180]
  EXPECT_DOUBLE_EQ(h.metrics()["time_s"].get<double>(), 0.2);
  EXPECT_EQ(h.metrics()["rows"], 3);

  // count stops earlier.
  Harness two("attitude", {{"mode", "csv"}, {"path", log.string()}, {"count", 2}});
  EXPECT_EQ(run(two, 10).size(), 2u);
  fs::remove_all(d);
}

TEST(AttitudeCsv, ResampledAtTheTickRateOtherColumnsAndUnits) {
  fs::path d = kestrel::test::scratch_dir("attitude_resample");
  // ArduPilot-like names, time in ms, angles in rad; yaw crosses +-pi between rows 2 and 3.
  const double p = std::numbers::pi;
  std::string text = "TimeMS,Yaw,Roll,Pitch\n";
  auto row = [&](double ms, double yaw, double roll, double pitch) {
    text += std::to_string(ms) + "," + std::to_string(yaw) + "," + std::to_string(roll) + "," +
            std::to_string(pitch) + "\n";
  };
  row(1000, 0.0, 0.0, 0.1);
  row(1100, 0.5, 0.2, 0.1);
  row(1200, p - 0.1, 0.1, -0.1);
  row(1300, -p + 0.1, 0.0, -0.1);
  fs::path log = write(d / "att.csv", text);
  Harness h("attitude", {{"mode", "csv"},
                         {"path", log.string()},
                         {"time_column", "TimeMS"},
                         {"time_unit", "ms"},
                         {"roll_column", "Roll"},
                         {"pitch_column", "Pitch"},
                         {"yaw_column", "Yaw"},
                         {"angle_unit", "rad"},
                         {"resample", true},
                         {"fps", 20}});
  auto a = run(h, 20);
  EXPECT_TRUE(h.ended());
  ASSERT_EQ(a.size(), 7u);  // t = 1.0, 1.05, ..., 1.3 s
  EXPECT_NEAR(a[0].pitch, 0.1, 1e-6);
  EXPECT_NEAR(a[1].roll, 0.1, 1e-6);  // half way between rows 1 and 2
  EXPECT_NEAR(a[1].yaw, 0.25, 1e-6);
  EXPECT_NEAR(a[2].roll, 0.2, 1e-6);
  EXPECT_NEAR(a[3].pitch, 0.0, 1e-6);
  EXPECT_NEAR(std::abs(a[5].yaw), p, 2e-6);  // the shorter arc: through pi, not through 0
  EXPECT_NEAR(a[6].yaw, -p + 0.1, 2e-6);
  EXPECT_NEAR(h.metrics()["time_s"].get<double>(), 1.3, 1e-9);
  fs::remove_all(d);
}

TEST(AttitudeCsv, BadFilesAndMissingColumnsAreNamed) {
  fs::path d = kestrel::test::scratch_dir("attitude_bad");
  auto error = [&](const std::string& name, const std::string& text,
                   nlohmann::json params = nlohmann::json::object()) {
    fs::path f = write(d / name, text);
    params["mode"] = "csv";
    params["path"] = f.string();
    Harness h("attitude", params);
    return process_error(h);
  };
  const std::string f = (d / "cell.csv").string();
  EXPECT_THAT(error("cell.csv", "time,roll,pitch,yaw\n0,1,2,3\n0.1,1,x2,3\n"),
              HasSubstr("'" + f + "' line 3, column 3 ('pitch'): 'x2' is not a number"));
  EXPECT_THAT(error("column.csv", "t,roll,yaw\n0,1,3\n"),
              HasSubstr("'" + (d / "column.csv").string() +
                        "' line 1: no column 'time' (time_column) in the header; its columns: "
                        "t, roll, yaw"));
  EXPECT_THAT(error("pitch.csv", "t,roll,yaw\n0,1,3\n", {{"time_column", "t"}}),
              HasSubstr("line 1: no column 'pitch' (pitch_column)"));
  EXPECT_THAT(error("short.csv", "time,roll,pitch,yaw\n0,1,2,3\n0.1,1,2\n"),
              HasSubstr("'" + (d / "short.csv").string() + "' line 3: has 3 fields"));
  EXPECT_THAT(error("empty.csv", "# nothing\n"),
              HasSubstr("'" + (d / "empty.csv").string() + "': no header line"));
  EXPECT_THAT(error("header.csv", "time,roll,pitch,yaw\n"),
              HasSubstr("'" + (d / "header.csv").string() + "': no rows after the header"));
  EXPECT_THAT(error("back.csv", "time,roll,pitch,yaw\n0,1,2,3\n0.2,1,2,3\n0.1,1,2,3\n",
                    {{"resample", true}}),
              HasSubstr("line 4, column 1 ('time'): time '0.1' is not after the row before's"));
  // Without a yaw column yaw is 0; without a path, or a file, validate refuses.
  fs::path no_yaw = write(d / "no_yaw.csv", "time,roll,pitch\n0,1,2\n");
  Harness h("attitude", {{"mode", "csv"}, {"path", no_yaw.string()}, {"yaw_column", ""}});
  auto a = run(h, 1);
  ASSERT_EQ(a.size(), 1u);
  EXPECT_EQ(a[0].yaw, 0.0);
  EXPECT_THAT(kestrel::test::param_error("attitude", {{"mode", "csv"}}), HasSubstr("path is set"));
  EXPECT_THROW(Harness("attitude", {{"mode", "csv"}, {"path", (d / "none.csv").string()}}),
               kestrel::Error);
  fs::remove_all(d);
}

// In a graph, `path` is resolved against the graph file's folder, whatever the working one.
TEST(AttitudeCsv, AGraphReadsItsLogBesideIt) {
  fs::path d = kestrel::test::scratch_dir("attitude_graph");
  write(d / "att.csv", "time,roll,pitch,yaw\n0,1,2,3\n0.1,4,5,6\n");
  write(d / "g.json", R"({"executor": {"kind": "sequential"}, "nodes": [
    {"id": "imu", "type": "attitude", "params": {"mode": "csv", "path": "att.csv"}},
    {"id": "log", "type": "jsonl", "inputs": {"in": "imu.attitude"},
     "params": {"file": "out.jsonl"}}]})");
  auto c = kestrel::test::run_command("cd / && " + std::string(KESTREL_RUNNER) + " run " +
                                      (d / "g.json").string() + " --log-level warn");
  ASSERT_EQ(c.status, 0) << c.out;
  std::ifstream in(d / "out.jsonl");
  std::vector<nlohmann::json> lines;
  for (std::string line; std::getline(in, line);) lines.push_back(nlohmann::json::parse(line));
  ASSERT_EQ(lines.size(), 2u);
  EXPECT_EQ(lines[1]["type"], "attitude");
  EXPECT_NEAR(lines[1]["value"]["roll"].get<double>(), 4 * kDeg, 1e-12);
  EXPECT_NEAR(lines[1]["value"]["yaw"].get<double>(), 6 * kDeg, 1e-12);
  fs::remove_all(d);
}

TEST(AttitudeSynthetic, SinusoidsReachTheirAmplitudeAndRepeat) {
  nlohmann::json p = {
      {"amplitude_deg", {12, 7}}, {"period_s", {2, 3}}, {"phase_deg", {0, 90}}, {"yaw_deg", 10},
      {"yaw_rate_dps", 5},        {"fps", 50},          {"count", 300}};
  Harness h("attitude", p), again("attitude", p);
  auto a = run(h, 400), b = run(again, 400);
  EXPECT_TRUE(h.ended());
  ASSERT_EQ(a.size(), 300u);  // 6 s: three roll periods, two pitch periods
  double roll_max = 0, pitch_max = 0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    roll_max = std::max(roll_max, std::abs(a[i].roll));
    pitch_max = std::max(pitch_max, std::abs(a[i].pitch));
    EXPECT_EQ(a[i].roll, b[i].roll);
  }
  EXPECT_NEAR(roll_max, 12 * kDeg, 1e-9);  // sampled at its peaks: t = 0.5 s, ...
  EXPECT_NEAR(pitch_max, 7 * kDeg, 1e-9);
  EXPECT_NEAR(a[0].roll, 0.0, 1e-12);
  EXPECT_NEAR(a[0].pitch, 7 * kDeg, 1e-12);   // phase 90 deg: starts at its peak
  EXPECT_NEAR(a[25].roll, 12 * kDeg, 1e-12);  // t = 0.5 s, a quarter period
  EXPECT_NEAR(a[100].yaw, 20 * kDeg, 1e-12);  // t = 2 s
  EXPECT_THAT(kestrel::test::param_error("attitude", {{"period_s", {2}}}),
              HasSubstr("period_s takes [roll, pitch], got 1 values"));
}

// ZED-like VGA: 672x376, f 350 px.
kv::StereoCamera vga() {
  kv::StereoCamera c;
  c.focal_px = 350;
  c.principal = {335.5, 187.5};
  c.baseline_m = 0.12;
  c.size = {672, 376};
  return c;
}

// Eq. (3.7) with yaw 0: level -> body.
cv::Matx33d tilt(double roll, double pitch) { return kv::world_to_body(roll, pitch, 0); }

// The depth (body forward) a camera tilted by `m` sees of the plane 5 m ahead of it in the
// level frame: the ray b = (1, x, y) meets level x = 5 at t = 5 / (M^T b)_x.
cv::Mat tilted_plane_depth(const kv::StereoCamera& c, const cv::Matx33d& m, double ahead) {
  cv::Mat d(c.size, CV_32F);
  for (int v = 0; v < d.rows; ++v) {
    for (int u = 0; u < d.cols; ++u) {
      cv::Vec3d b(1, (u - c.principal.x) / c.focal_px, (v - c.principal.y) / c.focal_px);
      double level_x = (m.t() * b)[0];
      d.at<float>(v, u) = level_x > 0 ? float(ahead / level_x) : 0.0f;
    }
  }
  return d;
}

TEST(Erect, APlaneSeenRolledAndPitchedIsFiveMetresAheadAgain) {
  const kv::StereoCamera cam = vga();
  const double roll = 10 * kDeg, pitch = -8 * kDeg;
  const cv::Matx33d m = tilt(roll, pitch);
  cv::Mat tilted = tilted_plane_depth(cam, m, 5.0);
  Harness h("erect");
  h.input("attitude", kestrel::Attitude{roll, pitch, 0.3});
  h.input("camera", cam);
  h.input("depth", kestrel::Depth{tilted});
  h.process();
  ASSERT_EQ(h.outputs<kestrel::Depth>("depth").size(), 1u);
  EXPECT_TRUE(h.outputs<kestrel::Image>("image").empty());  // not wired
  const cv::Mat& level = h.outputs<kestrel::Depth>("depth")[0]->metres;
  ASSERT_EQ(level.size(), cam.size);
  ASSERT_EQ(level.type(), CV_32F);
  int valid = 0, off = 0;
  double raw_worst = 0;
  for (int v = 0; v < level.rows; ++v) {
    for (int u = 0; u < level.cols; ++u) {
      float z = level.at<float>(v, u);
      if (tilted.at<float>(v, u) > 0)
        raw_worst = std::max(raw_worst, std::abs(tilted.at<float>(v, u) - 5.0) / 5.0);
      if (z == 0) continue;  // no source: outside the tilted view
      ++valid;
      off += std::abs(z - 5.0) > 0.05;
    }
  }
  EXPECT_EQ(off, 0) << "erected depths more than 1% off 5 m";
  EXPECT_GT(valid, level.total() * 7 / 10) << "most of the level view was in the tilted one";
  EXPECT_GT(raw_worst, 0.05) << "the tilted depths differ: a copy would not do";
  // The level centre's ray was in view: it has a depth.
  EXPECT_NEAR(level.at<float>(188, 336), 5.0, 1e-4);
  EXPECT_EQ(h.metrics()["rebuilds"], 1);
}

TEST(Erect, AMarkedPointLandsWhereALevelCameraSeesIt) {
  const kv::StereoCamera cam = vga();
  const double f = cam.focal_px, cx = cam.principal.x, cy = cam.principal.y;
  const double roll = 10 * kDeg, pitch = -8 * kDeg;
  const cv::Matx33d m = tilt(roll, pitch);
  // A point 5 m ahead, 1 m right and 0.5 m up in the level frame...
  const cv::Vec3d p_level(5.0, 1.0, -0.5);
  const cv::Point2d level_px(cx + f * p_level[1] / p_level[0], cy + f * p_level[2] / p_level[0]);
  // ...where the tilted camera sees it: a Gaussian spot there.
  const cv::Vec3d b = m * p_level;
  const cv::Point2d tilted_px(cx + f * b[1] / b[0], cy + f * b[2] / b[0]);
  ASSERT_GT(cv::norm(tilted_px - level_px), 20.0) << "the tilt moves it";
  cv::Mat img(cam.size, CV_8U);
  for (int v = 0; v < img.rows; ++v) {
    for (int u = 0; u < img.cols; ++u) {
      double r2 = std::pow(u - tilted_px.x, 2) + std::pow(v - tilted_px.y, 2);
      img.at<std::uint8_t>(v, u) = cv::saturate_cast<std::uint8_t>(250 * std::exp(-r2 / 8));
    }
  }
  Harness h("erect");
  h.input("attitude", kestrel::Attitude{roll, pitch, 0});
  h.input("camera", cam);
  h.input("image", kestrel::Image{img, "mono8"});
  h.process();
  auto out = h.outputs<kestrel::Image>("image");
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(out[0]->encoding, "mono8");
  EXPECT_TRUE(h.outputs<kestrel::Depth>("depth").empty());
  cv::Moments mo = cv::moments(out[0]->mat);
  ASSERT_GT(mo.m00, 0);
  const cv::Point2d found(mo.m10 / mo.m00, mo.m01 / mo.m00);
  EXPECT_LT(cv::norm(found - level_px), 1.0) << "found " << found << ", level " << level_px;
}

// The simulator's own renderer (kestrel_vision's StereoScene, which synthetic_stereo draws
// with): the erected depth of a rolled and pitched camera is the level camera's depth.
TEST(Erect, TheTiltedSceneErectedIsTheLevelScene) {
  kv::StereoSceneSettings settings;
  settings.layout = "landmark";
  const kv::StereoScene scene(settings);
  const kv::StereoCamera cam = vga();
  kv::StereoRenderWork work;
  cv::RNG rng(1);
  cv::Mat gray, tilted, level;
  kv::CameraPose pose;  // 1 m above the floor, the landmark 5 m north
  pose.roll = 10 * kDeg;
  pose.pitch = -8 * kDeg;
  scene.render(pose, cam, 0, 0, rng, gray, &tilted, work);
  kv::CameraPose flat;
  scene.render(flat, cam, 0, 0, rng, gray, &level, work);

  Harness h("erect");
  h.input("attitude", kestrel::Attitude{pose.roll, pose.pitch, 0});
  h.input("camera", cam);
  h.input("depth", kestrel::Depth{tilted});
  h.process();
  const cv::Mat& erected = h.outputs<kestrel::Depth>("depth").at(0)->metres;
  // Away from depth edges (where the nearest pixel may come from either side; there the
  // level depth changes by more than 10% within a pixel) and nearer than the walls: within
  // 1%, plus half the depth change across the pixel's neighbours (the nearest source pixel
  // is up to ~0.7 px from the exact ray: on the floor near the horizon that is more than 1%).
  cv::Mat lo, hi;
  cv::erode(level, lo, cv::Mat());
  cv::dilate(level, hi, cv::Mat());
  int compared = 0, off = 0, face = 0;
  for (int v = 0; v < level.rows; ++v) {
    for (int u = 0; u < level.cols; ++u) {
      float z = level.at<float>(v, u), e = erected.at<float>(v, u);
      float change = hi.at<float>(v, u) - lo.at<float>(v, u);
      if (e == 0 || z > 20 || change > 0.1f * z) continue;
      ++compared;
      off += std::abs(e - z) > 0.01f * z + 0.5f * change;
      face += std::abs(z - 4.7f) < 1e-3f;  // the landmark's face, 4.7 m north
    }
  }
  EXPECT_GT(compared, 50000);
  EXPECT_GT(face, 5000);
  EXPECT_LT(off, compared / 200) << off << " of " << compared << " more than 1% off";
}

TEST(Erect, WiringAttitudeAndSizeErrors) {
  const kv::StereoCamera cam = vga();
  Harness none("erect");
  none.input("attitude", kestrel::Attitude{});
  none.input("camera", cam);
  EXPECT_THAT(process_error(none), HasSubstr("neither input image nor depth is wired"));

  // Before the first attitude: nothing out, counted.
  Harness early("erect");
  early.input("camera", cam);
  early.input("depth", kestrel::Depth{cv::Mat(cam.size, CV_32F, cv::Scalar(3))});
  early.process();
  EXPECT_TRUE(early.outputs<kestrel::Depth>("depth").empty());
  EXPECT_EQ(early.metrics()["skipped"], 1);

  Harness small("erect");
  small.input("attitude", kestrel::Attitude{});
  small.input("camera", cam);
  small.input("image", kestrel::Image{cv::Mat(100, 200, CV_8UC3), "bgr8"});
  EXPECT_THAT(process_error(small), HasSubstr("image is 200x100, the camera's size 672x376"));

  // Level in, level out; the same attitude again rebuilds nothing.
  Harness level("erect");
  cv::Mat d(cam.size, CV_32F, cv::Scalar(2.5));
  for (int i = 0; i < 3; ++i) {
    level.input("attitude", kestrel::Attitude{0, 0, 0.1 * i});  // yaw does not matter
    level.input("camera", cam);
    level.input("depth", kestrel::Depth{d});
    level.process();
  }
  EXPECT_EQ(cv::norm(level.outputs<kestrel::Depth>("depth")[2]->metres, d, cv::NORM_INF), 0);
  EXPECT_EQ(level.metrics()["rebuilds"], 1);
  EXPECT_EQ(level.metrics()["frames"], 3);
}

kv::DepthObject object(double depth, double x, int pixels = 500) {
  kv::DepthObject o;
  o.depth_m = depth;
  o.x_m = x;
  o.pixels = pixels;
  o.box = {300, 100, 60, 200};
  return o;
}
kv::DepthObjects objects(std::vector<kv::DepthObject> items) {
  kv::DepthObjects o;
  o.items = std::move(items);
  o.frame_size = {672, 376};
  return o;
}


TEST(LandmarkOdometry, PositionFromTheLandmarkTurnedByTheYaw) {
  Harness h("landmark_odometry", {{"landmark_ned", {10.0, 2.0, -1.5}}, {"max_depth_m", 10}});
  const kestrel::Attitude att{2 * kDeg, -3 * kDeg, 30 * kDeg};
  // Frame 0: an object beyond max_depth_m, and the landmark 4 m ahead and 0.5 m right.
  h.input("objects", objects({object(4.0, 0.5), object(15.0, 0.0)}));
  h.input("attitude", att);
  h.process();
  // Frame 1: a nearer object appears; the landmark (3.8 m, 0.45 m) is the one predicted.
  h.input("objects", objects({object(2.0, -1.0), object(3.8, 0.45)}));
  h.input("attitude", att);
  h.process();
  // Frame 2: nothing seen: the last pose is held.
  h.input("objects", objects({}));
  h.input("attitude", att);
  h.process();
  auto poses = h.outputs<kestrel::Pose>("pose");
  ASSERT_EQ(poses.size(), 3u);
  // north = 10 - (cos 30 * 4 - sin 30 * 0.5) = 6.785898, east = 2 - (sin 30 * 4 + cos 30 * 0.5)
  // = -0.433013.
  EXPECT_NEAR(poses[0]->position.x(), 6.785898, 1e-6);
  EXPECT_NEAR(poses[0]->position.y(), -0.433013, 1e-6);
  EXPECT_NEAR(poses[0]->position.z(), -1.5, 1e-12);
  // 10 - (cos 30 * 3.8 - sin 30 * 0.45), 2 - (sin 30 * 3.8 + cos 30 * 0.45).
  EXPECT_NEAR(poses[1]->position.x(), 6.934103, 1e-6);
  EXPECT_NEAR(poses[1]->position.y(), -0.289711, 1e-6);
  EXPECT_EQ(poses[2]->position, poses[1]->position);
  // The orientation is the attitude's, body to world: the transpose of eq. (3.7)'s matrix.
  const cv::Matx33d r = kv::world_to_body(att.roll, att.pitch, att.yaw).t();
  const Eigen::Matrix3d q = poses[0]->orientation.toRotationMatrix();
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) EXPECT_NEAR(q(i, j), r(i, j), 1e-12) << i << "," << j;
  }
  auto m = h.metrics();
  EXPECT_EQ(m["frames"], 3);
  EXPECT_EQ(m["seen"], 2);
  EXPECT_NEAR(m["landmark_seen_fraction"].get<double>(), 2.0 / 3.0, 1e-12);
  EXPECT_EQ(m["acquired"], 1);
}

TEST(LandmarkOdometry, NoAttitudeIsYawZeroNothingBeforeTheFirstSightingAndReacquired) {
  Harness h("landmark_odometry",
            {{"landmark_ned", {5.0, 0.0, -1.5}}, {"lost_frames", 2}, {"gate_m", 0.5}});
  h.input("objects", objects({object(0.2, 0.0, 3)}));  // too few pixels: not a landmark
  h.process();
  EXPECT_TRUE(h.outputs<kestrel::Pose>("pose").empty());
  h.input("objects", objects({object(4.0, -0.25)}));
  h.process();
  auto p = h.outputs<kestrel::Pose>("pose");
  ASSERT_EQ(p.size(), 1u);
  EXPECT_NEAR(p[0]->position.x(), 1.0, 1e-12);
  EXPECT_NEAR(p[0]->position.y(), 0.25, 1e-12);
  EXPECT_TRUE(p[0]->orientation.isApprox(Eigen::Quaterniond::Identity()));
  // 2 m off the prediction: outside the gate, not the landmark; twice, and it is lost.
  for (int i = 0; i < 2; ++i) {
    h.input("objects", objects({object(2.0, -0.25)}));
    h.process();
  }
  p = h.outputs<kestrel::Pose>("pose");
  ASSERT_EQ(p.size(), 3u);
  EXPECT_EQ(p[2]->position, p[0]->position);
  // Lost: taken afresh, the nearest candidate.
  h.input("objects", objects({object(2.0, -0.25)}));
  h.process();
  p = h.outputs<kestrel::Pose>("pose");
  EXPECT_NEAR(p.back()->position.x(), 3.0, 1e-12);
  EXPECT_EQ(h.metrics()["acquired"], 2);
  EXPECT_NEAR(h.metrics()["landmark_seen_fraction"].get<double>(), 2.0 / 5.0, 1e-12);

  EXPECT_THAT(kestrel::test::param_error("landmark_odometry", {{"landmark_ned", {1, 2}}}),
              HasSubstr("landmark_ned takes [north, east, down], got 2 values"));
  EXPECT_THAT(kestrel::test::param_error("landmark_odometry", nlohmann::json::object()),
              HasSubstr("landmark_ned"));
}

}  // namespace
