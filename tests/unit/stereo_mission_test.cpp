// The stereo missions flown whole (thesis ch. 3.1-3.2), at a quarter of the ZED's pixels
// (336x188) so that a run takes seconds: the avoidance graph through its obstacle field and
// the yaw setpoint facing two poles. tests/bench/stereo.sh flies them at 672x376 over five
// seeds.
#include <gtest/gtest.h>

#include "test_util.hpp"

using kestrel::test::run_graph;

namespace {

// The sets that halve the image side: the disparity range and the least object halve too.
std::vector<std::string> quarter(std::vector<std::string> sets) {
  for (const char* s : {"camera.width=336", "camera.height=188", "disparity.num_disparities=32",
                        "objects.min_pixels=60"}) {
    sets.emplace_back(s);
  }
  return sets;
}

}  // namespace

// Under the sanitizers (a Debug build, ten times slower) a flight takes minutes: there the
// graphs run their first frames as Graphs.stereo_*, and every node runs in stereo_test.
#ifdef KESTREL_SANITIZED
#define SKIP_WHEN_SANITIZED() GTEST_SKIP() << "minutes long in the sanitizer build"
#else
#define SKIP_WHEN_SANITIZED() (void)0
#endif

TEST(StereoMission, TheAvoidanceGraphFliesThroughTheFieldWithoutACollision) {
  SKIP_WHEN_SANITIZED();
  auto m = run_graph("stereo_avoidance.json", quarter({"camera.seed=2"}), "score");
  EXPECT_EQ(m.at("collisions"), 0) << m.dump();
  EXPECT_GT(m.at("min_clearance_m").get<double>(), 0.0) << m.dump();
  // 15 s at up to 1 m/s: it slows and slides past obstacles, but gets through the field's
  // first part (which starts 4 m ahead).
  EXPECT_GT(m.at("progress_m").get<double>(), 9.0) << m.dump();
}

TEST(StereoMission, TheYawSetpointFacesThePairWithinThreeSeconds) {
  SKIP_WHEN_SANITIZED();
  auto m = run_graph("stereo_yaw.json", quarter({}), "score");
  const double converged = m.at("yaw_converged_s").get<double>();
  EXPECT_GE(converged, 0.0) << m.dump();
  EXPECT_LE(converged, 3.0) << m.dump();
  // Over the last two seconds the setpoint scatters around the truth (Fig 3.10) with no
  // large bias.
  EXPECT_LT(std::abs(m.at("yaw_error_deg_mean").get<double>()), 3.0) << m.dump();
  EXPECT_GT(m.at("yaw_frames").get<int>(), 30) << m.dump();
}

TEST(StereoMission, ErectMakesTheLandmarkOdometrySeveralTimesCloser) {
  SKIP_WHEN_SANITIZED();
  // 5 s of roll and pitch swinging by 15 degrees; both chains see the same depth maps.
  auto m = run_graph("landmark_odometry.json",
                   quarter({"imu.count=150", "objects_raw.min_pixels=60"}));
  const double erected = m.at("score").at("odometry_error_m_mean").get<double>();
  const double raw = m.at("score_raw").at("odometry_error_m_mean").get<double>();
  EXPECT_GT(erected, 0.0) << m.dump();
  EXPECT_LT(erected, 0.25) << m.dump();
  EXPECT_GT(raw, 3 * erected) << m.dump();
  EXPECT_GT(m.at("odometry").at("landmark_seen_fraction").get<double>(), 0.9) << m.dump();
}
