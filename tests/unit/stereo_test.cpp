// The stereo flight stack (thesis ch. 3): the synthetic stereo world, disparity and depth,
// depth_fill, object_depth, yaw_setpoint, collision_area and flight_score.
#include <gtest/gtest.h>

#include <cmath>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/stereo.hpp>
#include <kestrel/vision/stereo_scene.hpp>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "test_util.hpp"

using kestrel::testing::Harness;
using kestrel::vision::DepthObject;
using kestrel::vision::DepthObjects;
using kestrel::vision::StereoCamera;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

// The ZED-like camera of synthetic_stereo's defaults: 672x376, 90 degrees, 0.12 m.
StereoCamera zed() {
  StereoCamera c;
  c.size = {672, 376};
  c.focal_px = 336.0;
  c.principal = {335.5, 187.5};
  c.baseline_m = 0.12;
  return c;
}

DepthObject object(double depth, double x_m, cv::Rect box) {
  DepthObject o;
  o.depth_m = depth;
  o.x_m = x_m;
  o.box = box;
  o.pixels = box.area();
  return o;
}

}  // namespace

TEST(StereoScene, DepthOfAPoleTheFloorAndTheRightViewsShift) {
  kestrel::vision::StereoSceneSettings s;
  s.layout = "pair";
  kestrel::vision::StereoScene scene(s);
  ASSERT_EQ(scene.objects().size(), 2u);
  StereoCamera cam = zed();
  kestrel::vision::CameraPose pose;  // at the origin, 1 m up, facing north, level
  cv::RNG rng(1);
  kestrel::vision::StereoRenderWork work;
  cv::Mat left, right, depth;
  scene.render(pose, cam, 0, 0, rng, left, &depth, work);
  scene.render(pose, cam, cam.baseline_m, 0, rng, right, nullptr, work);
  ASSERT_EQ(depth.size(), cam.size);
  // Pole A (4 m north, radius 0.2) straight ahead: its front at 3.8 m.
  EXPECT_NEAR(depth.at<float>(187, 336), 3.8, 0.01);
  // The bottom row at the left edge sees the floor: h f / (y - cy) = 336 / 187.5.
  EXPECT_NEAR(depth.at<float>(375, 0), 336.0 / 187.5, 0.01);
  // The upper rows see the hall's far wall (30 m north) beside the poles: z = 30 m.
  EXPECT_NEAR(depth.at<float>(20, 600), 30.0, 0.05);
  // The right camera sees the pole f B / z = 10.6 px further left: the best match of a
  // patch on the pole lies there.
  cv::Mat patch = left(cv::Rect(326, 150, 21, 21)), score;
  cv::matchTemplate(right(cv::Rect(296, 150, 51, 21)), patch, score, cv::TM_SQDIFF);
  cv::Point best;
  cv::minMaxLoc(score, nullptr, nullptr, &best);
  EXPECT_NEAR(326 - (296 + best.x), 336 * 0.12 / 3.8, 1.0);
  // A clearance is the distance to the nearest surface: 3.8 m from the origin.
  EXPECT_NEAR(scene.clearance({0, 0}), 3.8, 1e-9);
  EXPECT_NEAR(scene.clearance({4, 0}), -0.2, 1e-9);
}

TEST(StereoScene, ARolledCameraSeesTheFloorTilted) {
  kestrel::vision::StereoSceneSettings s;
  s.layout = "landmark";
  kestrel::vision::StereoScene scene(s);
  StereoCamera cam = zed();
  kestrel::vision::CameraPose pose;
  pose.roll = 10 * kDeg;  // right side down
  cv::RNG rng(1);
  kestrel::vision::StereoRenderWork work;
  cv::Mat gray, depth;
  scene.render(pose, cam, 0, 0, rng, gray, &depth, work);
  // Rolled right, the image's right side looks lower: the floor comes nearer there. On the
  // bottom row, the floor's depth at column x is h / (yn cos r - xn sin r) with xn, yn the
  // pixel's normalised coordinates.
  for (int x : {20, 650}) {
    double xn = (x - 335.5) / 336, yn = (375 - 187.5) / 336;
    double expected = 1.0 / (yn * std::cos(pose.roll) + xn * std::sin(pose.roll));
    EXPECT_NEAR(depth.at<float>(375, x), expected, 0.01 * expected) << x;
  }
}

TEST(SyntheticStereo, EmitsAPairTheCameraAndTheTruth) {
  Harness h("synthetic_stereo", {{"layout", "pair"}, {"count", 2}, {"width", 336}, {"height", 188}});
  h.process();
  auto left = h.outputs<kestrel::Image>("left");
  auto right = h.outputs<kestrel::Image>("right");
  auto camera = h.outputs<StereoCamera>("camera");
  auto truth = h.outputs<kestrel::vision::StereoTruth>("truth");
  ASSERT_EQ(left.size(), 1u);
  EXPECT_EQ(left[0]->mat.size(), cv::Size(336, 188));
  EXPECT_EQ(left[0]->encoding, "mono8");
  EXPECT_EQ(right[0]->mat.size(), cv::Size(336, 188));
  EXPECT_NEAR(camera[0]->focal_px, 168.0, 1e-9);  // 90 degrees over 336 px
  EXPECT_NEAR(camera[0]->baseline_m, 0.12, 1e-12);
  // A at (4, 0), B at (6, 0.35): the line from A to B is 80 degrees off the image's x
  // axis, so the turn that shows them side by side is 80 degrees left.
  EXPECT_NEAR(truth[0]->pair_delta_yaw / kDeg, -std::atan2(2.0, 0.35) / kDeg, 1e-9);
  EXPECT_NEAR(truth[0]->clearance_m, 3.8, 1e-9);
  h.process();
  h.process();
  EXPECT_TRUE(h.ended());
}

TEST(SyntheticStereo, FliesTheCommandedVelocity) {
  Harness h("synthetic_stereo", {{"layout", "field"}, {"width", 64}, {"height", 48},
                                 {"response_s", 0.001}, {"fps", 10}});
  for (int i = 0; i < 11; ++i) {
    h.input("velocity", kestrel::VelocitySetpoint{1.0, 0.5, 0, 0.0});
    h.process();
  }
  auto truth = h.outputs<kestrel::vision::StereoTruth>("truth");
  // Ten steps of 0.1 s at 1 m/s north and 0.5 m/s east (the lag is a millisecond).
  EXPECT_NEAR(truth.back()->pose.north, 1.0, 0.01);
  EXPECT_NEAR(truth.back()->pose.east, 0.5, 0.01);
  EXPECT_NEAR(truth.back()->time_s, 1.0, 1e-9);
}

TEST(Disparity, DepthOfTheSyntheticPairIsWithinThreePercent) {
  Harness camera("synthetic_stereo", {{"layout", "pair"}, {"count", 1}});
  camera.process();
  Harness disparity("disparity", {{"num_disparities", 64}, {"block_size", 5}});
  disparity.input("left", *camera.outputs<kestrel::Image>("left")[0]);
  disparity.input("right", *camera.outputs<kestrel::Image>("right")[0]);
  disparity.process();
  auto d = disparity.outputs<kestrel::Image>("disparity");
  ASSERT_EQ(d.size(), 1u);
  EXPECT_EQ(d[0]->encoding, "f32");
  Harness depth("depth");
  depth.input("disparity", *d[0]);
  depth.input("camera", *camera.outputs<StereoCamera>("camera")[0]);
  depth.process();
  const cv::Mat& z = depth.outputs<kestrel::Depth>("depth")[0]->metres;
  const cv::Mat& truth = camera.outputs<kestrel::Depth>("depth_truth")[0]->metres;
  // Over pole A's face (3.8 m, 10.6 px), the median depth is within 3 %: semi-global
  // matching's sub-pixel fit pulls a disparity towards the nearest integer (pixel locking),
  // here by about a quarter of a pixel.
  std::vector<float> values;
  for (int y = 120; y < 250; ++y) {
    for (int x = 330; x < 342; ++x) {
      if (z.at<float>(y, x) > 0) values.push_back(z.at<float>(y, x) / truth.at<float>(y, x));
    }
  }
  ASSERT_GT(values.size(), 1000u);
  std::nth_element(values.begin(), values.begin() + long(values.size() / 2), values.end());
  EXPECT_NEAR(values[values.size() / 2], 1.0, 0.03);
  // The left border, num_disparities columns wide, has no match: unknown.
  EXPECT_EQ(cv::countNonZero(z(cv::Rect(0, 0, 60, 376))), 0);
}

TEST(Disparity, APairOfTwoSizesIsRefusedNamingBoth) {
  Harness h("disparity");
  h.input("left", kestrel::Image{cv::Mat(40, 64, CV_8U, cv::Scalar(1)), "mono8"});
  h.input("right", kestrel::Image{cv::Mat(40, 60, CV_8U, cv::Scalar(1)), "mono8"});
  try {
    h.process();
    FAIL() << "a pair of two sizes went through";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), testing::HasSubstr("left view is 64x40, right view 60x40"));
  }
  EXPECT_THAT(kestrel::test::param_error("disparity", {{"num_disparities", 40}}),
              testing::HasSubstr("multiple of 16"));
}

TEST(DepthFill, ClosesHolesInsideAnObjectAndFillsBesideItFromTheBackground) {
  cv::Mat z(20, 40, CV_32F, cv::Scalar(6.0f));
  z(cv::Rect(10, 5, 12, 10)).setTo(3.0f);  // an object at 3 m on a 6 m background
  z(cv::Rect(14, 8, 2, 2)).setTo(0.0f);    // a hole inside it: the close fills it
  z(cv::Rect(22, 0, 4, 20)).setTo(0.0f);   // an occlusion hole right of it, 4 wide
  z(cv::Rect(2, 16, 20, 3)).setTo(0.0f);   // joins it below the object: 24 long, 3 high
  Harness h("depth_fill", {{"close_size", 3}, {"max_fill_px", 8}});
  h.input("depth", kestrel::Depth{z.clone()});
  h.process();
  const cv::Mat& out = h.outputs<kestrel::Depth>("depth")[0]->metres;
  EXPECT_FLOAT_EQ(out.at<float>(8, 14), 3.0f);
  EXPECT_FLOAT_EQ(out.at<float>(9, 15), 3.0f);
  // The run beside the object takes the farther neighbour, the background.
  EXPECT_FLOAT_EQ(out.at<float>(10, 23), 6.0f);
  EXPECT_FLOAT_EQ(out.at<float>(2, 24), 6.0f);
  // The object keeps its edge.
  EXPECT_FLOAT_EQ(out.at<float>(10, 21), 3.0f);
  EXPECT_FLOAT_EQ(out.at<float>(10, 9), 6.0f);
  // Too high for the close and too long for the rows: unknown it stays.
  EXPECT_EQ(cv::countNonZero(out(cv::Rect(2, 16, 24, 3))), 0);
  auto m = h.metrics();
  EXPECT_NEAR(m["invalid_before"].get<double>(), (4 + 80 + 60) / 800.0, 1e-9);
  EXPECT_NEAR(m["invalid_after"].get<double>(), 72 / 800.0, 1e-9);
}

TEST(ObjectDepth, TheModeOfEachSurfaceNearestFirst) {
  StereoCamera cam = zed();
  cv::Mat z(376, 672, CV_32F, cv::Scalar(0.0f));
  cv::RNG rng(3);
  // A at 3 m (with a tenth of its pixels wrong, at 3.4 m, scattered), B at 5 m beside it,
  // touching: a depth step, so two objects. A speck of 50 pixels is no object.
  cv::Mat a = z(cv::Rect(300, 100, 60, 150));
  a.setTo(3.0f);
  for (int i = 0; i < 900; ++i) a.at<float>(rng.uniform(0, 150), rng.uniform(0, 60)) = 3.4f;
  z(cv::Rect(360, 80, 80, 120)).setTo(5.0f);
  z(cv::Rect(100, 300, 10, 5)).setTo(2.0f);
  Harness h("object_depth", {{"min_pixels", 200}});
  h.input("depth", kestrel::Depth{z});
  h.input("camera", cam);
  h.input("truth", kestrel::Depth{cv::Mat(376, 672, CV_32F, cv::Scalar(3.0f))});
  h.process();
  auto out = h.outputs<DepthObjects>("objects")[0];
  ASSERT_EQ(out->items.size(), 2u);
  EXPECT_NEAR(out->items[0].depth_m, 3.0, 0.01);
  EXPECT_EQ(out->items[0].box, cv::Rect(300, 100, 60, 150));
  // x of the box centre (column 329.5) at 3 m: (329.5 - 335.5) x 3 / 336.
  EXPECT_NEAR(out->items[0].x_m, -6 * 3.0 / 336, 1e-3);
  EXPECT_NEAR(out->items[1].depth_m, 5.0, 0.01);
  EXPECT_EQ(out->items[1].box, cv::Rect(360, 80, 80, 120));
  // Against a truth of 3 m everywhere: A's error 0, B's 2/3; the median of two is A's bin.
  auto m = h.metrics();
  EXPECT_EQ(m["scored"].get<int>(), 2);
  EXPECT_LT(m["depth_rel_error_median"].get<double>(), 0.005);
}

TEST(ObjectDepth, TheFloorIsNoObject) {
  // A level camera 1 m up sees the floor at h f / (y - cy) on each row below the horizon.
  StereoCamera cam = zed();
  cv::Mat z(376, 672, CV_32F, cv::Scalar(0.0f));
  for (int y = 200; y < 376; ++y) z.row(y).setTo(336.0 / (y - 187.5));
  z(cv::Rect(300, 60, 40, 200)).setTo(4.0f);  // a pole standing on it
  Harness with("object_depth", {{"camera_height_m", 1.0}});
  with.input("depth", kestrel::Depth{z});
  with.input("camera", cam);
  with.process();
  auto objects = with.outputs<DepthObjects>("objects")[0];
  ASSERT_EQ(objects->items.size(), 1u);
  EXPECT_NEAR(objects->items[0].depth_m, 4.0, 0.01);
  Harness without("object_depth");
  without.input("depth", kestrel::Depth{z});
  without.input("camera", cam);
  without.process();
  EXPECT_GT(without.outputs<DepthObjects>("objects")[0]->items.size(), 1u);
}

TEST(YawSetpoint, Equations31To33) {
  Harness h("yaw_setpoint", {{"gain", 2.5}, {"max_yaw_rate_deg", 45}, {"max_speed_mps", 4}});
  DepthObjects objects;
  objects.frame_size = {672, 376};
  // A 4 m ahead and 0.5 m left, B 5 m ahead and 0.5 m right: x_AB = 1, depth step 1.
  objects.items = {object(4.0, -0.5, {}), object(5.0, 0.5, {})};
  h.input("objects", objects);
  h.process();
  auto pair = h.outputs<kestrel::vision::PairYaw>("pair")[0];
  ASSERT_TRUE(pair->valid);
  EXPECT_NEAR(pair->x_ab, 1.0, 1e-12);
  EXPECT_NEAR(pair->d_ab, std::sqrt(2.0), 1e-12);
  EXPECT_NEAR(pair->delta_yaw, -std::acos(1 / std::sqrt(2.0)), 1e-12);  // 45 deg left
  EXPECT_NEAR(pair->radius_m, 4.0 + std::sqrt(3.0) / 2, 1e-12);
  auto v = h.outputs<kestrel::VelocitySetpoint>("velocity")[0];
  // w_z = 2.5 x -45 deg, limited to -45 deg/s; v_by = -r w_z: right, orbiting the pair.
  EXPECT_NEAR(v->yaw_rate, -45 * kDeg, 1e-12);
  EXPECT_NEAR(v->vy, (4.0 + std::sqrt(3.0) / 2) * 45 * kDeg, 1e-9);
  EXPECT_EQ(v->vx, 0.0);
  // One object only: the command holds, then stops after lost_frames.
  objects.items.resize(1);
  for (int i = 0; i < 10; ++i) {
    h.input("objects", objects);
    h.process();
  }
  auto all = h.outputs<kestrel::VelocitySetpoint>("velocity");
  EXPECT_NEAR(all[5]->yaw_rate, -45 * kDeg, 1e-12);
  EXPECT_EQ(all.back()->yaw_rate, 0.0);
  EXPECT_FALSE(h.outputs<kestrel::vision::PairYaw>("pair").back()->valid);
}

TEST(CollisionArea, WarnsWhereTheDronesBoxMeetsAnObjectAndSteersToTheNearestFreeSide) {
  Harness h("collision_area", {{"drone_width_m", 0.6}, {"margin_m", 0.15},
                               {"cruise_mps", 1.0}, {"max_lateral_mps", 1.0},
                               {"lateral_gain", 1.5}});
  h.unwire("overlay");
  DepthObjects objects;
  objects.frame_size = {672, 376};
  // At 3 m the image is 6 m wide (eq. 3.4), 112 px a metre (eq. 3.5): the drone with its
  // margins is 100.8 px wide. An object over columns 300-371 meets it.
  objects.items = {object(3.0, 0.0, {300, 100, 72, 150})};
  h.input("objects", objects);
  h.input("camera", zed());
  h.process();
  auto v = h.outputs<kestrel::VelocitySetpoint>("velocity")[0];
  // Free once the box clears column 372: offset >= (372 + 50.4 - 335.5) / 112 = 0.776 m,
  // 0.80 m in steps of 0.05 (the left side needs as much; right wins the tie).
  EXPECT_NEAR(h.metrics()["free_offset_m"].get<double>(), 0.80, 1e-9);
  EXPECT_NEAR(v->vy, 1.0, 1e-12);  // 1.5 x 0.8, limited to 1 m/s
  EXPECT_NEAR(v->vx, 1.0, 1e-12);  // 3 m: not yet slowing
  EXPECT_EQ(h.metrics()["warnings"].get<int>(), 1);
  // At 1.5 m it slows: (1.5 - 0.8) / (2 - 0.8) of cruise.
  objects.items = {object(1.5, 0.0, {250, 50, 172, 250})};
  h.input("objects", objects);
  h.input("camera", zed());
  h.process();
  EXPECT_NEAR(h.outputs<kestrel::VelocitySetpoint>("velocity")[1]->vx, 0.7 / 1.2, 1e-9);
  // An object beside the path, or beyond warn_depth_m, passes the command as it is.
  objects.items = {object(3.0, 0.0, {500, 100, 40, 150}), object(8.0, 0.0, {300, 100, 72, 150})};
  h.input("objects", objects);
  h.input("camera", zed());
  h.input("velocity", kestrel::VelocitySetpoint{0.5, 0.2, 0, 0.1});
  h.process();
  auto passed = h.outputs<kestrel::VelocitySetpoint>("velocity")[2];
  EXPECT_EQ(passed->vx, 0.5);
  EXPECT_EQ(passed->vy, 0.2);
  EXPECT_EQ(passed->yaw_rate, 0.1);
  EXPECT_EQ(h.metrics()["warnings"].get<int>(), 2);
}

TEST(CollisionArea, RemembersAnObstacleBesideTheFlankUntilItIsBehind) {
  Harness h("collision_area", {{"drone_width_m", 0.6}, {"margin_m", 0.15}, {"guard_m", 0.5},
                               {"frame_dt_s", 0.1}, {"memory_behind_m", 0.95}});
  h.unwire("overlay");
  DepthObjects seen, none;
  seen.frame_size = none.frame_size = {672, 376};
  // At 1.5 m, columns 156-201 are 0.80-0.60 m left of the axis: beside the drone's flank
  // (0.3 + 0.15 + 0.5 = 0.95 m), clear of its box. Seen once, then never again.
  seen.items = {object(1.5, -0.7, {156, 100, 45, 150})};
  const kestrel::VelocitySetpoint left_slide{1.0, -0.5, 0, 0}, right_slide{1.0, 0.5, 0, 0};
  std::vector<double> vy;
  for (int frame = 1; frame <= 27; ++frame) {
    h.input("objects", frame == 1 ? seen : none);
    h.input("camera", zed());
    h.input("velocity", frame == 27 ? right_slide : left_slide);
    h.process();
    vy.push_back(h.outputs<kestrel::VelocitySetpoint>("velocity").back()->vy);
    if (frame == 25) {
      EXPECT_EQ(h.metrics()["remembered"].get<int>(), 1);
    }
  }
  // At 1 m/s and 0.1 s a frame it is 1.5 - 0.1 (k - 1) m ahead at frame k: 0.9 m behind at
  // frame 25, 1.0 m at frame 26, where it is forgotten. Until then the left slide is
  // refused; then it passes.
  for (int k = 1; k <= 25; ++k) EXPECT_EQ(vy[k - 1], 0.0) << "frame " << k;
  EXPECT_EQ(vy[25], -0.5);
  EXPECT_EQ(h.metrics()["remembered"].get<int>(), 0);
  EXPECT_EQ(h.metrics()["closed_frames"].get<int>(), 25);
  EXPECT_EQ(vy[26], 0.5);  // the right side was never closed
  EXPECT_EQ(h.metrics()["warnings"].get<int>(), 0);
}

TEST(CollisionArea, AnObstacleRememberedOnTheLeftIsOnTheRightAfterAQuarterTurnLeft) {
  Harness h("collision_area", {{"drone_width_m", 0.6}, {"margin_m", 0.15}, {"guard_m", 0.5},
                               {"frame_dt_s", 0.1}});
  h.unwire("overlay");
  DepthObjects seen, none;
  seen.frame_size = none.frame_size = {672, 376};
  seen.items = {object(1.0, -0.7, {67, 100, 67, 100})};  // 0.80-0.60 m left at 1 m
  auto step = [&](const DepthObjects& objects, kestrel::VelocitySetpoint command) {
    h.input("objects", objects);
    h.input("camera", zed());
    h.input("velocity", command);
    h.process();
    return *h.outputs<kestrel::VelocitySetpoint>("velocity").back();
  };
  EXPECT_EQ(step(seen, {1.0, -0.5, 0, 0}).vy, 0.0);
  // 0.5 m forward in five frames (the last one moved by the next frame): beside it.
  for (int i = 0; i < 4; ++i) step(none, {1.0, 0, 0, 0});
  EXPECT_EQ(step(none, {0, -0.5, 0, 0}).vy, 0.0);
  // A quarter turn left (10 frames at -90 deg/s): what was 0.7 m to the left, 0.5 m ahead,
  // is now 0.5 m to the right and 0.7 m ahead.
  for (int i = 0; i < 10; ++i) step(none, {0, 0, 0, -90 * kDeg});
  EXPECT_EQ(step(none, {0, -0.5, 0, 0}).vy, -0.5);
  EXPECT_EQ(step(none, {0, 0.5, 0, 0}).vy, 0.0);
}

TEST(CollisionArea, ASlideTowardsARememberedObstacleStopsAtTheFlankThroughTheLag) {
  // At 1.5 m, columns 604-644 are 1.199-1.377 m right of the axis: outside the flank (0.3 +
  // 0.15 + 0.536 = 0.986 m) by 0.213 m. The drone slides right at 0.5 m/s, 0.1 s a frame,
  // and stops sliding on the frame the remembered face crosses into the flank.
  auto first_refused = [](double response_s) {
    Harness h("collision_area", {{"drone_width_m", 0.6}, {"margin_m", 0.15}, {"guard_m", 0.536},
                                 {"frame_dt_s", 0.1}, {"response_s", response_s}});
    h.unwire("overlay");
    DepthObjects seen, none;
    seen.frame_size = none.frame_size = {672, 376};
    seen.items = {object(1.5, 1.3, {604, 100, 40, 150})};
    for (int frame = 1; frame <= 20; ++frame) {
      h.input("objects", frame == 1 ? seen : none);
      h.input("camera", zed());
      h.input("velocity", kestrel::VelocitySetpoint{0, 0.5, 0, 0});
      h.process();
      if (h.outputs<kestrel::VelocitySetpoint>("velocity").back()->vy == 0) return frame;
    }
    return -1;
  };
  // Following the command at once: 0.05 m a frame, 0.20 m after 4 moves and 0.25 m after 5,
  // so at frame 6.
  EXPECT_EQ(first_refused(0.0), 6);
  // Through a 0.3 s lag (in steps of 0.05 s, the velocity 0.5 (1 - e^(-t / 0.3))): 0.181 m
  // after 6 moves, 0.226 m after 7, so at frame 8.
  EXPECT_EQ(first_refused(0.3), 8);
}

TEST(FlightScore, CountsCollisionsOnceEachAndTheYawError) {
  Harness h("flight_score", {{"drone_radius_m", 0.3}, {"converge_deg", 3.0}});
  auto truth = [](double t, double clearance, double delta_deg) {
    kestrel::vision::StereoTruth s;
    s.time_s = t;
    s.clearance_m = clearance;
    s.pose.north = t;
    s.pair_delta_yaw = delta_deg * kDeg;
    return s;
  };
  const double clearances[] = {2.0, 0.2, 0.1, 1.0, 0.25, 1.0};
  const double deltas[] = {-40, -20, -5, -2, -1, -2.5};
  for (int i = 0; i < 6; ++i) {
    h.input("truth", truth(i * 0.5, clearances[i], deltas[i]));
    kestrel::vision::PairYaw p;
    p.valid = true;
    p.delta_yaw = (deltas[i] + (i % 2 ? 2.0 : -2.0)) * kDeg;
    h.input("pair", p);
    h.process();
  }
  auto m = h.metrics();
  EXPECT_EQ(m["collisions"].get<int>(), 2);  // into 0.2 (stays at 0.1), then into 0.25
  EXPECT_NEAR(m["min_clearance_m"].get<double>(), 0.1 - 0.3, 1e-12);
  EXPECT_NEAR(m["progress_m"].get<double>(), 2.5, 1e-12);
  EXPECT_NEAR(m["yaw_converged_s"].get<double>(), 1.5, 1e-12);  // below 3 deg from t = 1.5
  EXPECT_NEAR(m["yaw_error_deg_mean"].get<double>(), 0.0, 1e-9);
  EXPECT_NEAR(m["yaw_error_deg_std"].get<double>(), 2.0 * std::sqrt(6.0 / 5.0), 1e-9);
}
