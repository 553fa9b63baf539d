// The stereo camera (thesis ch. 3): calibration files, rectification, the `stereo` source on
// files a test writes, the `stereo_calibrate` sink and the synthetic rig it is scored on.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <kestrel/pipeline.hpp>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/atomic_file.hpp>
#include <kestrel/vision/stereo.hpp>
#include <kestrel/vision/stereo_calibration.hpp>
#include <map>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "test_util.hpp"

using kestrel::testing::Harness;
using kestrel::vision::StereoCalibration;
using testing::HasSubstr;
namespace fs = std::filesystem;

namespace {

// The rig of graphs/stereo_calibrate.json: 672x376, 350 px, 0.12 m, turned a degree.
constexpr double kFocal = 350, kBaseline = 0.12, kK1 = -0.05;
const std::vector<double> kRotationDeg = {0.4, -1.0, 0.3};
const nlohmann::json kRig = {{"focal_px", kFocal},  {"baseline_m", kBaseline},
                             {"k1", kK1},           {"right_rotation_deg", kRotationDeg},
                             {"encoding", "mono8"}, {"noise_sigma", 1.0}};

// The synthetic rig's calibration, exactly (synthetic_chessboard's doc).
StereoCalibration true_rig(cv::Size size = {672, 376}) {
  StereoCalibration c;
  c.image_size = size;
  c.K1 = (cv::Mat_<double>(3, 3) << kFocal, 0, (size.width - 1) / 2.0, 0, kFocal,
          (size.height - 1) / 2.0, 0, 0, 1);
  c.K2 = c.K1.clone();
  c.D1 = (cv::Mat_<double>(1, 5) << kK1, 0, 0, 0, 0);
  c.D2 = c.D1.clone();
  cv::Rodrigues(cv::Vec3d(kRotationDeg[0], kRotationDeg[1], kRotationDeg[2]) * (CV_PI / 180), c.R);
  c.T = -c.R * (cv::Mat_<double>(3, 1) << kBaseline, 0, 0);
  return c;
}

double max_abs_diff(const cv::Mat& a, const cv::Mat& b) { return cv::norm(a, b, cv::NORM_INF); }

template <class F>
std::string error_of(F&& fn) {
  try {
    fn();
  } catch (const kestrel::Error& e) {
    return e.what();
  }
  return "";
}

// ---- the calibration file ----

TEST(StereoCalibrationFile, SavesAndLoadsTheSameNumbersInEachFormat) {
  fs::path d = kestrel::test::scratch_dir("stereo_file");
  StereoCalibration c = true_rig();
  c.rms = 0.0625;
  for (const char* name : {"rig.yml", "rig.xml", "rig.json", "deeper/rig.yaml"}) {
    SCOPED_TRACE(name);
    kestrel::vision::save_stereo_calibration(d / name, c);
    EXPECT_FALSE(fs::exists(kestrel::vision::part_path(d / name)));  // renamed into place
    StereoCalibration back = kestrel::vision::load_stereo_calibration(d / name);
    EXPECT_EQ(back.image_size, c.image_size);
    for (auto [a, b] : {std::pair{&back.K1, &c.K1},
                        {&back.D1, &c.D1},
                        {&back.K2, &c.K2},
                        {&back.D2, &c.D2},
                        {&back.R, &c.R},
                        {&back.T, &c.T}}) {
      ASSERT_EQ(a->size(), b->size());
      EXPECT_LT(max_abs_diff(*a, *b), 1e-12);  // written with 16 significant digits
    }
    ASSERT_TRUE(back.rms.has_value());
    EXPECT_NEAR(*back.rms, 0.0625, 1e-12);
    EXPECT_NEAR(back.baseline_m(), kBaseline, 1e-12);
  }
  // Distortion as a column and T as a row (as some tools write them), floats: the same rig.
  StereoCalibration other = true_rig();
  other.D1 = other.D1.t();
  other.T = other.T.t();
  other.K2.convertTo(other.K2, CV_32F);
  other.rms.reset();
  kestrel::vision::save_stereo_calibration(d / "other.yml", other);
  StereoCalibration back = kestrel::vision::load_stereo_calibration(d / "other.yml");
  EXPECT_EQ(back.D1.size(), cv::Size(5, 1));
  EXPECT_EQ(back.T.size(), cv::Size(1, 3));
  EXPECT_LT(max_abs_diff(back.K2, true_rig().K2), 1e-4);
  EXPECT_FALSE(back.rms.has_value());
  fs::remove_all(d);
}

// A good file's text with one key's value replaced (or the key dropped: "").
std::string calibration_text(const std::map<std::string, std::string>& changes = {}) {
  std::map<std::string, std::string> keys = {
      {"image_width", "672"},
      {"image_height", "376"},
      {"K1",
       "!!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n  data: [350., 0., 335.5, 0., "
       "350., 187.5, 0., 0., 1.]"},
      {"D1", "!!opencv-matrix\n  rows: 1\n  cols: 5\n  dt: d\n  data: [0., 0., 0., 0., 0.]"},
      {"K2",
       "!!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n  data: [350., 0., 335.5, 0., "
       "350., 187.5, 0., 0., 1.]"},
      {"D2", "!!opencv-matrix\n  rows: 5\n  cols: 1\n  dt: d\n  data: [0., 0., 0., 0., 0.]"},
      {"R",
       "!!opencv-matrix\n  rows: 3\n  cols: 3\n  dt: d\n  data: [1., 0., 0., 0., 1., 0., "
       "0., 0., 1.]"},
      {"T", "!!opencv-matrix\n  rows: 3\n  cols: 1\n  dt: d\n  data: [-0.12, 0., 0.]"},
  };
  for (const auto& [k, v] : changes) {
    if (v.empty()) {
      keys.erase(k);
    } else {
      keys[k] = v;
    }
  }
  std::string text = "%YAML:1.0\n---\n";
  for (const auto& [k, v] : keys) text += k + ": " + v + "\n";
  return text;
}

std::string matrix(int rows, int cols, const std::string& data, const char* dt = "d") {
  return "!!opencv-matrix\n  rows: " + std::to_string(rows) + "\n  cols: " + std::to_string(cols) +
         "\n  dt: " + dt + "\n  data: [" + data + "]";
}

TEST(StereoCalibrationFile, EveryBadFileIsRefusedNamingTheFileAndTheKey) {
  fs::path d = kestrel::test::scratch_dir("stereo_bad");
  fs::path good = d / "good.yml";
  std::ofstream(good) << calibration_text();
  EXPECT_NO_THROW(kestrel::vision::load_stereo_calibration(good));

  struct Case {
    const char* name;
    std::string text;  // the file's content
    kestrel::ErrorCode code;
    std::string says;  // after the file's name
  };
  const std::vector<Case> cases = {
      {"empty.yml", "", kestrel::ErrorCode::kIo, "is not an OpenCV FileStorage file"},
      {"prose.yml", "this is not a calibration\n", kestrel::ErrorCode::kIo,
       "is not an OpenCV FileStorage file"},
      {"binary.yml", std::string("\x89PNG\r\n\x1a\n\0\0\0\rIHDR", 16), kestrel::ErrorCode::kIo,
       "is not an OpenCV FileStorage file"},
      {"list.yml", "%YAML:1.0\n---\n- 1\n- 2\n", kestrel::ErrorCode::kIo, "no keys at its top"},
      {"broken.xml",
       "<?xml version=\"1.0\"?>\n<opencv_storage>\n<K1 type_id=", kestrel::ErrorCode::kIo,
       "an XML file that does not end with </opencv_storage> (cut short?)"},
      {"broken.json", "{\n  \"image_width\": 672,\n  \"K1\": {", kestrel::ErrorCode::kIo,
       "is not an OpenCV FileStorage file"},
      {"no_k2.yml", calibration_text({{"K2", ""}}), kestrel::ErrorCode::kParam,
       "key 'K2' is missing"},
      {"no_width.yml", calibration_text({{"image_width", ""}}), kestrel::ErrorCode::kParam,
       "key 'image_width' is missing"},
      {"k1_shape.yml", calibration_text({{"K1", matrix(2, 3, "1, 0, 0, 0, 1, 0")}}),
       kestrel::ErrorCode::kParam, "key 'K1' is 2x3, expected 3x3"},
      {"d1_shape.yml", calibration_text({{"D1", matrix(1, 3, "0, 0, 0")}}),
       kestrel::ErrorCode::kParam, "key 'D1' is 1x3, expected 1x4, 1x5, 1x8, 1x12 or 1x14"},
      {"d2_shape.yml", calibration_text({{"D2", matrix(2, 5, "0, 0, 0, 0, 0, 0, 0, 0, 0, 0")}}),
       kestrel::ErrorCode::kParam, "key 'D2' is 2x5"},
      {"r_shape.yml", calibration_text({{"R", matrix(2, 2, "1, 0, 0, 1")}}),
       kestrel::ErrorCode::kParam, "key 'R' is 2x2, expected 3x3"},
      {"t_shape.yml", calibration_text({{"T", matrix(2, 1, "-0.12, 0")}}),
       kestrel::ErrorCode::kParam, "key 'T' is 2x1, expected 3x1"},
      {"width_zero.yml", calibration_text({{"image_width", "0"}}), kestrel::ErrorCode::kParam,
       "key 'image_width' is 0, expected > 0"},
      {"height_negative.yml", calibration_text({{"image_height", "-376"}}),
       kestrel::ErrorCode::kParam, "key 'image_height' is -376, expected > 0"},
      {"width_huge.yml", calibration_text({{"image_width", "100000"}}),
       kestrel::ErrorCode::kParam, "key 'image_width' is 100000, expected at most 16384"},
      {"width_text.yml", calibration_text({{"image_width", "wide"}}), kestrel::ErrorCode::kParam,
       "key 'image_width' is not an integer"},
      {"k1_text.yml", calibration_text({{"K1", "a camera"}}), kestrel::ErrorCode::kParam,
       "key 'K1' is not a matrix"},
      {"k1_short.yml", calibration_text({{"K1", matrix(3, 3, "350, 0, 335.5")}}),
       kestrel::ErrorCode::kParam, "key 'K1' is not a valid matrix"},
      {"k1_huge.yml", calibration_text({{"K1", matrix(100000, 100000, "1")}}),
       kestrel::ErrorCode::kParam, "key 'K1' is 100000x100000"},
      {"k1_nan.yml",
       calibration_text({{"K1", matrix(3, 3, ".nan, 0, 335.5, 0, 350, 187.5, 0, 0, 1")}}),
       kestrel::ErrorCode::kParam, "key 'K1' holds a value that is not finite"},
      {"k2_focal.yml",
       calibration_text({{"K2", matrix(3, 3, "-350, 0, 335.5, 0, 350, 187.5, 0, 0, 1")}}),
       kestrel::ErrorCode::kParam, "key 'K2' has focal lengths -350"},
      {"r_not_rotation.yml", calibration_text({{"R", matrix(3, 3, "2, 0, 0, 0, 1, 0, 0, 0, 1")}}),
       kestrel::ErrorCode::kParam, "key 'R' is not a rotation"},
      {"t_zero.yml", calibration_text({{"T", matrix(3, 1, "0, 0, 0")}}), kestrel::ErrorCode::kParam,
       "key 'T' is zero"},
      {"rms_text.yml", calibration_text({{"rms", "low"}}), kestrel::ErrorCode::kParam,
       "key 'rms' is not a number"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    fs::path file = d / c.name;
    std::ofstream(file, std::ios::binary) << c.text;
    try {
      kestrel::vision::load_stereo_calibration(file);
      ADD_FAILURE() << "no throw";
    } catch (const kestrel::Error& e) {
      EXPECT_EQ(e.code(), c.code);
      EXPECT_THAT(e.what(), HasSubstr("calibration '" + file.string() + "'"));
      EXPECT_THAT(e.what(), HasSubstr(c.says));
    }
  }
  try {
    kestrel::vision::load_stereo_calibration(d / "missing.yml");
    ADD_FAILURE() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_EQ(e.code(), kestrel::ErrorCode::kIo);
    EXPECT_THAT(e.what(),
                HasSubstr("calibration '" + (d / "missing.yml").string() + "' does not exist"));
  }
  EXPECT_THAT(error_of([&] { kestrel::vision::load_stereo_calibration(d); }),
              HasSubstr("' is not a file"));
  // Saving a malformed calibration writes nothing.
  StereoCalibration bad = true_rig();
  bad.K1 = cv::Mat::eye(2, 2, CV_64F);
  EXPECT_THAT(error_of([&] { kestrel::vision::save_stereo_calibration(d / "bad.yml", bad); }),
              HasSubstr("key 'K1' is 2x2, expected 3x3"));
  EXPECT_FALSE(fs::exists(d / "bad.yml"));
  fs::remove_all(d);
}

TEST(StereoCalibrationFile, RectifyGivesTheCameraAndRowAlignedPoints) {
  StereoCalibration c = true_rig();
  auto r = kestrel::vision::rectify(c);
  EXPECT_EQ(r.left_map1.type(), CV_16SC2);
  EXPECT_EQ(r.left_map1.size(), c.image_size);
  EXPECT_EQ(r.camera.size, c.image_size);
  EXPECT_NEAR(r.camera.focal_px, r.P1.at<double>(0, 0), 1e-9);
  EXPECT_NEAR(r.camera.principal.x, r.P1.at<double>(0, 2), 1e-9);
  EXPECT_NEAR(r.camera.baseline_m, kBaseline, 1e-9);  // |T| when R is a pure rotation
  // The rectified focal length: the cameras' rescaled so that (alpha 0) only valid pixels
  // remain, within a few percent of it for this rig.
  EXPECT_NEAR(r.camera.focal_px, kFocal, 0.05 * kFocal);
  // Points seen by both cameras, undistorted and rectified as the maps do: equal rows, and a
  // disparity that gives their depth back.
  std::vector<cv::Point3d> world = {{-0.3, -0.2, 1.0}, {0.2, 0.1, 2.0}, {0.0, 0.25, 4.0}};
  std::vector<cv::Point2d> pl, pr, rl, rr;
  cv::Vec3d rvec;
  cv::Rodrigues(c.R, rvec);
  cv::projectPoints(world, cv::Vec3d(), cv::Vec3d(), c.K1, c.D1, pl);
  cv::projectPoints(world, rvec, cv::Vec3d(c.T), c.K2, c.D2, pr);
  cv::undistortPoints(pl, rl, c.K1, c.D1, r.R1, r.P1);
  cv::undistortPoints(pr, rr, c.K2, c.D2, r.R2, r.P2);
  for (std::size_t i = 0; i < world.size(); ++i) {
    EXPECT_NEAR(rl[i].y, rr[i].y, 1e-6) << i;
    // Depth along the rectified left axis: R1 turns the left camera a fraction of a degree.
    const double z = (cv::Matx33d(r.R1) * cv::Vec3d(world[i].x, world[i].y, world[i].z))[2];
    EXPECT_NEAR(r.camera.depth(rl[i].x - rr[i].x), z, 1e-6 * z) << i;
  }
  // A rig whose "right" camera is on the left, or above: refused, said why.
  StereoCalibration swapped = true_rig();
  swapped.T = -swapped.T;
  EXPECT_THAT(error_of([&] { kestrel::vision::rectify(swapped); }), HasSubstr("cameras swapped?"));
  StereoCalibration vertical = true_rig();
  vertical.T = (cv::Mat_<double>(3, 1) << 0, -0.12, 0);
  EXPECT_THAT(error_of([&] { kestrel::vision::rectify(vertical); }),
              HasSubstr("only a horizontal rig is supported"));
  EXPECT_THAT(error_of([&] { kestrel::vision::rectify(c, {}, 2); }),
              HasSubstr("alpha 2.000000 is outside [-1, 1]"));
}

// ---- the synthetic rig and the calibration graph ----

// Pairs of the synthetic rig written as left/NNN.png and right/NNN.png under `d`.
void write_pairs(const fs::path& d, int count, std::uint64_t seed = 7) {
  nlohmann::json p = kRig;
  p["count"] = count;
  p["seed"] = seed;
  Harness rig("synthetic_chessboard", p);
  for (int i = 0; i < count; ++i) rig.process();
  fs::create_directories(d / "left");
  fs::create_directories(d / "right");
  auto l = rig.outputs<kestrel::Image>("left"), r = rig.outputs<kestrel::Image>("right");
  for (int i = 0; i < count; ++i) {
    char name[16];
    std::snprintf(name, sizeof name, "%03d.png", i);
    cv::imwrite((d / "left" / name).string(), l[std::size_t(i)]->mat);
    cv::imwrite((d / "right" / name).string(), r[std::size_t(i)]->mat);
  }
}

std::vector<cv::Point2f> board_corners(const cv::Mat& gray) {
  std::vector<cv::Point2f> c;
  if (!cv::findChessboardCorners(gray, {9, 6}, c)) return {};
  cv::cornerSubPix(gray, c, {5, 5}, {-1, -1},
                   cv::TermCriteria(cv::TermCriteria::COUNT | cv::TermCriteria::EPS, 40, 1e-3));
  return c;
}

// The largest row difference between corresponding corners of a pair, in pixels.
double row_error(const cv::Mat& left, const cv::Mat& right) {
  auto l = board_corners(left), r = board_corners(right);
  EXPECT_EQ(l.size(), 54u);
  EXPECT_EQ(r.size(), 54u);
  if (l.size() != r.size() || l.empty()) return 1e9;
  if ((l.back() - l.front()).dot(r.back() - r.front()) < 0) std::reverse(r.begin(), r.end());
  double worst = 0;
  for (std::size_t i = 0; i < l.size(); ++i)
    worst = std::max(worst, double(std::abs(l[i].y - r[i].y)));
  return worst;
}

TEST(SyntheticChessboard, RepeatsFromItsSeedAndGivesTheTruth) {
  nlohmann::json p = kRig;
  p["count"] = 2;
  p["seed"] = 5;
  Harness a("synthetic_chessboard", p), b("synthetic_chessboard", p);
  for (int i = 0; i < 3; ++i) {
    a.process();
    b.process();
  }
  EXPECT_TRUE(a.ended());
  auto la = a.outputs<kestrel::Image>("left"), lb = b.outputs<kestrel::Image>("left");
  auto ra = a.outputs<kestrel::Image>("right");
  ASSERT_EQ(la.size(), 2u);
  ASSERT_EQ(ra.size(), 2u);
  EXPECT_EQ(la[0]->mat.size(), cv::Size(672, 376));
  EXPECT_EQ(la[0]->encoding, "mono8");
  for (int i = 0; i < 2; ++i) EXPECT_EQ(max_abs_diff(la[i]->mat, lb[i]->mat), 0) << i;
  EXPECT_GT(cv::norm(la[0]->mat, ra[0]->mat, cv::NORM_L1), 0);  // two viewpoints
  auto truth = a.outputs<kestrel::vision::StereoCamera>("truth");
  ASSERT_EQ(truth.size(), 2u);
  EXPECT_DOUBLE_EQ(truth[0]->focal_px, kFocal);
  EXPECT_DOUBLE_EQ(truth[0]->baseline_m, kBaseline);
  EXPECT_DOUBLE_EQ(truth[0]->principal.x, 335.5);
  EXPECT_EQ(truth[0]->size, cv::Size(672, 376));
  // The whole board is in both views.
  std::vector<cv::Point2f> corners;
  EXPECT_TRUE(cv::findChessboardCorners(la[1]->mat, {9, 6}, corners));
  EXPECT_TRUE(cv::findChessboardCorners(ra[1]->mat, {9, 6}, corners));
  // A board too large for the views at that distance: said so, not looped on.
  nlohmann::json big = kRig;
  big["square_m"] = 0.3;
  Harness h("synthetic_chessboard", big);
  EXPECT_THAT(error_of([&] { h.process(); }), HasSubstr("wholly in both views"));
}

TEST(StereoCalibrateGraph, RecoversTheSyntheticRigsFocalLengthAndBaseline) {
  fs::path d = kestrel::test::scratch_dir("stereo_graph");
  auto p = kestrel::Pipeline::load(fs::path(KESTREL_SOURCE_DIR) / "graphs/stereo_calibrate.json",
                                   kestrel::test::registry(),
                                   {"calibrate.output=" + (d / "rig.yml").string()});
  kestrel::RunOptions o;
  o.stats_interval_s = 0;
  auto r = p->run(o);
  ASSERT_TRUE(r.ok) << r.error;
  const auto* n = r.find("calibrate");
  ASSERT_NE(n, nullptr);
  auto metric = [&](const char* key) { return n->metrics.at(key).get<double>(); };
  EXPECT_EQ(metric("pairs_seen"), 20);
  EXPECT_GE(metric("pairs_used"), 18);  // the graph's min_pairs is 12
  EXPECT_LT(metric("rms"), 0.2);        // pixels; about 0.06 on these views
  EXPECT_LT(std::abs(metric("focal_error")), 0.01);
  EXPECT_LT(std::abs(metric("baseline_error")), 0.01);

  StereoCalibration c = kestrel::vision::load_stereo_calibration(d / "rig.yml");
  EXPECT_EQ(c.image_size, cv::Size(672, 376));
  EXPECT_NEAR(c.K1.at<double>(0, 0), kFocal, 0.01 * kFocal);
  EXPECT_NEAR(c.K2.at<double>(1, 1), kFocal, 0.01 * kFocal);
  EXPECT_NEAR(c.baseline_m(), kBaseline, 0.01 * kBaseline);
  EXPECT_NEAR(c.K1.at<double>(0, 2), 335.5, 3.0);
  EXPECT_NEAR(c.D1.at<double>(0, 0), kK1, 0.01);
  // The rotation to within 0.3 degrees: a turn about y trades against the difference of the
  // two principal points (1 px is 0.16 degrees at 350 px), which views of a board pin down
  // only to a pixel or so (0.2 degrees here). What matters is that the calibration,
  // consistent in itself, rectifies: below.
  cv::Vec3d rvec;
  cv::Rodrigues(c.R, rvec);
  for (int i = 0; i < 3; ++i) EXPECT_NEAR(rvec[i] * 180 / CV_PI, kRotationDeg[i], 0.3) << i;
  ASSERT_TRUE(c.rms.has_value());
  EXPECT_NEAR(*c.rms, metric("rms"), 1e-9);

  // The file the graph wrote rectifies new views of the rig (other poses) to rows that agree
  // within half a pixel, through the stereo source.
  write_pairs(d, 2, 99);
  Harness h("stereo", {{"left", (d / "left").string()},
                       {"right", (d / "right").string()},
                       {"calibration", (d / "rig.yml").string()},
                       {"encoding", "mono8"}});
  h.process();
  h.process();
  auto l = h.outputs<kestrel::Image>("left"), rr = h.outputs<kestrel::Image>("right");
  ASSERT_EQ(l.size(), 2u);
  for (int i = 0; i < 2; ++i)
    EXPECT_LT(row_error(l[std::size_t(i)]->mat, rr[std::size_t(i)]->mat), 0.5) << i;
  auto cam = h.outputs<kestrel::vision::StereoCamera>("camera");
  EXPECT_NEAR(cam[0]->baseline_m, kBaseline, 0.01 * kBaseline);
  fs::remove_all(d);
}

TEST(StereoCalibrate, TooFewUsablePairsIsAnErrorAndWritesNothing) {
  fs::path d = kestrel::test::scratch_dir("stereo_few");
  Harness h("stereo_calibrate",
            {{"square_m", 0.05}, {"min_pairs", 3}, {"output", (d / "rig.yml").string()}});
  cv::Mat blank(240, 320, CV_8UC3, cv::Scalar(128, 128, 128));
  for (int i = 0; i < 4; ++i) {
    h.input("left", kestrel::Image{blank, "bgr8"});
    h.input("right", kestrel::Image{blank, "bgr8"});
    h.process();
  }
  EXPECT_EQ(h.metrics()["pairs_seen"], 4);
  EXPECT_EQ(h.metrics()["pairs_used"], 0);
  EXPECT_THAT(error_of([&] { h.stop(); }),
              HasSubstr("only 0 of 4 pairs showed the board (9x6 inner corners) in both images; "
                        "min_pairs is 3: '" +
                        (d / "rig.yml").string() + "' not written"));
  EXPECT_FALSE(fs::exists(d / "rig.yml"));

  // Two sides of different sizes: the pair is named.
  Harness sizes("stereo_calibrate", {{"square_m", 0.05}, {"output", (d / "rig.yml").string()}});
  sizes.input("left", kestrel::Image{blank, "bgr8"});
  sizes.input("right", kestrel::Image{cv::Mat(120, 160, CV_8UC3), "bgr8"});
  EXPECT_THAT(error_of([&] { sizes.process(); }),
              HasSubstr("pair 0: left is 320x240, right is 160x120"));
  // No square size: the param is required.
  EXPECT_THAT(kestrel::test::param_error("stereo_calibrate", {{"output", "x.yml"}}),
              HasSubstr("needs param 'square_m'"));
  fs::remove_all(d);
}

// ---- the stereo source on files ----

TEST(StereoSource, RectifiesFolderPairsSoThatRowsCorrespond) {
  fs::path d = kestrel::test::scratch_dir("stereo_rectify");
  write_pairs(d, 3);
  kestrel::vision::save_stereo_calibration(d / "rig.yml", true_rig());
  Harness h("stereo", {{"left", (d / "left").string()},
                       {"right", (d / "right").string()},
                       {"calibration", (d / "rig.yml").string()},
                       {"encoding", "mono8"}});
  for (int i = 0; i < 4; ++i) h.process();
  EXPECT_TRUE(h.ended());
  auto l = h.outputs<kestrel::Image>("left"), r = h.outputs<kestrel::Image>("right");
  auto cam = h.outputs<kestrel::vision::StereoCamera>("camera");
  ASSERT_EQ(l.size(), 3u);
  ASSERT_EQ(cam.size(), 3u);
  auto expected = kestrel::vision::rectify(true_rig()).camera;
  EXPECT_NEAR(cam[0]->focal_px, expected.focal_px, 1e-9);
  EXPECT_NEAR(cam[0]->baseline_m, kBaseline, 1e-9);
  EXPECT_EQ(cam[0]->size, cv::Size(672, 376));
  for (int i = 0; i < 3; ++i) {
    SCOPED_TRACE(i);
    EXPECT_EQ(l[std::size_t(i)]->encoding, "mono8");
    EXPECT_EQ(l[std::size_t(i)]->mat.size(), cv::Size(672, 376));
    EXPECT_LT(row_error(l[std::size_t(i)]->mat, r[std::size_t(i)]->mat), 0.5);
  }
  // Unrectified (rectify false), the same files have rows apart by pixels: the test above
  // is not passed by a rig that needs no rectification. `camera` is then K1 and |T|.
  Harness raw("stereo", {{"left", (d / "left/*.png").string()},
                         {"right", (d / "right/*.png").string()},
                         {"calibration", (d / "rig.yml").string()},
                         {"rectify", false},
                         {"encoding", "mono8"}});
  raw.process();
  auto rl = raw.outputs<kestrel::Image>("left"), rr = raw.outputs<kestrel::Image>("right");
  EXPECT_GT(row_error(rl[0]->mat, rr[0]->mat), 2.0);
  EXPECT_EQ(max_abs_diff(rl[0]->mat, cv::imread((d / "left/000.png").string(), 0)), 0);
  auto raw_cam = raw.outputs<kestrel::vision::StereoCamera>("camera");
  EXPECT_DOUBLE_EQ(raw_cam[0]->focal_px, kFocal);
  EXPECT_NEAR(raw_cam[0]->baseline_m, kBaseline, 1e-12);
  fs::remove_all(d);
}

TEST(StereoSource, ALeftImageWithoutItsRightPartnerIsNamedAtStart) {
  fs::path d = kestrel::test::scratch_dir("stereo_partner");
  fs::create_directories(d / "left");
  fs::create_directories(d / "right");
  cv::Mat px(24, 32, CV_8UC3, cv::Scalar(1, 2, 3));
  for (const char* f : {"0001.png", "0002.png", "0003.png"})
    cv::imwrite((d / "left" / f).string(), px);
  for (const char* f : {"0001.png", "0003.png"}) cv::imwrite((d / "right" / f).string(), px);
  std::ofstream(d / "right" / "notes.txt") << "not an image";  // not counted
  Harness h(
      "stereo",
      {{"left", (d / "left").string()}, {"right", (d / "right").string()}, {"rectify", false}});
  std::string e = error_of([&] { h.process(); });
  EXPECT_THAT(
      e, HasSubstr("left image '" + (d / "left" / "0002.png").string() + "' has no right partner"));
  EXPECT_THAT(e, HasSubstr("left '" + (d / "left").string() + "' has 3 images, right '" +
                           (d / "right").string() + "' has 2"));
  EXPECT_TRUE(h.outputs<kestrel::Image>("left").empty());

  // Names that do not agree (L_, R_): paired in order, so the counts are what is named.
  fs::create_directories(d / "l");
  fs::create_directories(d / "r");
  for (const char* f : {"L_1.png", "L_2.png", "L_3.png"}) cv::imwrite((d / "l" / f).string(), px);
  for (const char* f : {"R_1.png", "R_2.png"}) cv::imwrite((d / "r" / f).string(), px);
  Harness order("stereo",
                {{"left", (d / "l").string()}, {"right", (d / "r").string()}, {"rectify", false}});
  EXPECT_THAT(
      error_of([&] { order.process(); }),
      HasSubstr("left '" + (d / "l").string() + "' has 3 images, right '" + (d / "r").string() +
                "' has 2: '" + (d / "l" / "L_3.png").string() + "' has no right partner"));
  fs::remove_all(d);
}

TEST(StereoSource, PairsByNameFromGlobPatternsInOneFolder) {
  fs::path d = kestrel::test::scratch_dir("stereo_glob");
  // Both sides in one folder, told apart by the patterns. Pair i: left gray 10 i, right
  // 10 i + 1, so a left image that came with another's right one would show.
  for (int i = 0; i < 3; ++i) {
    const std::string n = std::string(1, char('a' + i));
    cv::imwrite((d / (n + "_left.png")).string(), cv::Mat(8, 8, CV_8UC1, cv::Scalar(10 * i)));
    cv::imwrite((d / (n + "_right.png")).string(), cv::Mat(8, 8, CV_8UC1, cv::Scalar(10 * i + 1)));
  }
  Harness h("stereo", {{"left", (d / "*_left.png").string()},
                       {"right", (d / "*_right.png").string()},
                       {"rectify", false},
                       {"encoding", "mono8"}});
  while (!h.ended()) h.process();
  auto l = h.outputs<kestrel::Image>("left"), r = h.outputs<kestrel::Image>("right");
  ASSERT_EQ(l.size(), 3u);
  for (std::size_t i = 0; i < 3; ++i) {
    EXPECT_EQ(l[i]->mat.at<unsigned char>(0, 0), 10 * i) << i;
    EXPECT_EQ(r[i]->mat.at<unsigned char>(0, 0), 10 * i + 1) << i;
  }
  // A pattern that matches nothing: named.
  Harness none("stereo", {{"left", (d / "*.jpg").string()},
                          {"right", (d / "*_right.png").string()},
                          {"rectify", false}});
  EXPECT_THAT(error_of([&] { none.process(); }),
              HasSubstr("left '" + (d / "*.jpg").string() + "' matches no file"));
  fs::remove_all(d);
}

TEST(StereoSource, ABadCalibrationFileFailsTheGraphAtValidate) {
  fs::path d = kestrel::test::scratch_dir("stereo_validate");
  fs::create_directories(d / "left");
  fs::create_directories(d / "right");
  std::ofstream(d / "rig.yml") << calibration_text({{"R", matrix(3, 2, "1, 0, 0, 1, 0, 0")}});
  std::string e = kestrel::test::graph_error(R"({"nodes": [
    {"id": "rig", "type": "stereo", "params": {"left": ")" +
                                             (d / "left").string() + R"(", "right": ")" +
                                             (d / "right").string() + R"(", "calibration": ")" +
                                             (d / "rig.yml").string() + R"("}}]})");
  EXPECT_THAT(e, HasSubstr("rig"));
  EXPECT_THAT(
      e, HasSubstr("calibration '" + (d / "rig.yml").string() + "': key 'R' is 3x2, expected 3x3"));
  fs::remove_all(d);
}

TEST(StereoSource, APairOfTwoSizesAndACalibrationOfAnotherSizeAreNamed) {
  fs::path d = kestrel::test::scratch_dir("stereo_sizes");
  fs::create_directories(d / "left");
  fs::create_directories(d / "right");
  cv::Mat small(240, 320, CV_8UC3, cv::Scalar(9, 9, 9));
  for (const char* f : {"a.png", "b.png"}) {
    cv::imwrite((d / "left" / f).string(), small);
  }
  cv::imwrite((d / "right" / "a.png").string(), small);
  cv::imwrite((d / "right" / "b.png").string(), cv::Mat(200, 300, CV_8UC3));
  Harness h(
      "stereo",
      {{"left", (d / "left").string()}, {"right", (d / "right").string()}, {"rectify", false}});
  h.process();  // pair 0 is fine
  EXPECT_THAT(
      error_of([&] { h.process(); }),
      HasSubstr("pair 1 ('" + (d / "left" / "b.png").string() + "', '" +
                (d / "right" / "b.png").string() + "'): left is 320x240, right is 300x200"));

  // Images of 320x240 against a calibration for 672x376: at start, both sizes and the file.
  kestrel::vision::save_stereo_calibration(d / "rig.yml", true_rig());
  Harness cal("stereo", {{"left", (d / "left").string()},
                         {"right", (d / "right").string()},
                         {"calibration", (d / "rig.yml").string()}});
  EXPECT_THAT(error_of([&] { cal.process(); }),
              HasSubstr("pair 0 ('" + (d / "left" / "a.png").string() + "', '" +
                        (d / "right" / "a.png").string() + "'): the images are 320x240, " +
                        "calibration '" + (d / "rig.yml").string() + "' is for 672x376"));

  // An unreadable image: named.
  std::ofstream(d / "right" / "a.png") << "not a png";
  Harness broken(
      "stereo",
      {{"left", (d / "left").string()}, {"right", (d / "right").string()}, {"rectify", false}});
  EXPECT_THAT(error_of([&] { broken.process(); }),
              HasSubstr("pair 0: cannot read '" + (d / "right" / "a.png").string() +
                        "' (not a readable image)"));
  fs::remove_all(d);
}

TEST(StereoSource, ParamsThatCannotWorkFailBeforeAnythingRuns) {
  fs::path d = kestrel::test::scratch_dir("stereo_params");
  fs::create_directories(d / "left");
  fs::create_directories(d / "right");
  const std::string l = (d / "left").string(), r = (d / "right").string();
  EXPECT_THAT(kestrel::test::param_error("stereo", {{"left", l}, {"right", r}}),
              HasSubstr("breaks rule 'rectify needs a calibration file'"));
  EXPECT_THAT(kestrel::test::param_error("stereo", {{"rectify", false}}),
              HasSubstr("breaks rule 'exactly one of left and left_device is set'"));
  EXPECT_THAT(kestrel::test::param_error(
                  "stereo", {{"left", l}, {"left_device", 0}, {"right", r}, {"rectify", false}}),
              HasSubstr("exactly one of left and left_device is set"));
  EXPECT_THAT(kestrel::test::param_error("stereo", {{"left", l}, {"rectify", false}}),
              HasSubstr("the right input is of the left one's kind"));
  EXPECT_THAT(
      kestrel::test::param_error(
          "stereo", {{"left", l}, {"right", r}, {"side_by_side", true}, {"rectify", false}}),
      HasSubstr("neither is set with side_by_side"));
  EXPECT_THAT(kestrel::test::param_error(
                  "stereo", {{"left", (d / "nope").string()}, {"right", r}, {"rectify", false}}),
              HasSubstr("left '" + (d / "nope").string() + "' does not exist"));
  // A bad calibration file fails at configure (validate), naming the file and the key.
  std::ofstream(d / "bad.yml") << calibration_text({{"T", ""}});
  EXPECT_THAT(kestrel::test::param_error(
                  "stereo", {{"left", l}, {"right", r}, {"calibration", (d / "bad.yml").string()}}),
              HasSubstr("calibration '" + (d / "bad.yml").string() + "': key 'T' is missing"));
  // An empty folder: at start.
  Harness empty("stereo", {{"left", l}, {"right", r}, {"rectify", false}});
  EXPECT_THAT(error_of([&] { empty.process(); }),
              HasSubstr("left '" + l + "' holds no image file"));
  fs::remove_all(d);
}

TEST(StereoSource, SplitsSideBySideFramesAndReadsVideoFiles) {
  fs::path d = kestrel::test::scratch_dir("stereo_sbs");
  fs::create_directories(d / "sbs");
  cv::Mat left(24, 32, CV_8UC3, cv::Scalar(10, 20, 30)),
      right(24, 32, CV_8UC3, cv::Scalar(200, 0, 0));
  cv::Mat both;
  cv::hconcat(left, right, both);
  cv::imwrite((d / "sbs" / "0.png").string(), both);
  cv::imwrite((d / "sbs" / "1.png").string(), both);
  Harness h("stereo", {{"left", (d / "sbs").string()}, {"side_by_side", true}, {"rectify", false}});
  for (int i = 0; i < 3; ++i) h.process();
  EXPECT_TRUE(h.ended());
  auto l = h.outputs<kestrel::Image>("left"), r = h.outputs<kestrel::Image>("right");
  ASSERT_EQ(l.size(), 2u);
  EXPECT_EQ(max_abs_diff(l[1]->mat, left), 0);
  EXPECT_EQ(max_abs_diff(r[1]->mat, right), 0);
  EXPECT_DOUBLE_EQ(h.outputs<kestrel::vision::StereoCamera>("camera")[0]->focal_px, 0);  // none

  // Two video files, one frame each per tick, as the video node reads them.
  for (const char* side : {"left", "right"}) {
    Harness w("video_writer", {{"file", (d / (std::string(side) + ".avi")).string()}, {"fps", 30}});
    for (int i = 0; i < 5; ++i) {
      w.input("image",
              kestrel::Image{cv::Mat(144, 176, CV_8UC3, cv::Scalar(40 * i, 100, 200)), "bgr8"});
      w.process();
    }
    w.stop();
  }
  Harness v("stereo", {{"left", (d / "left.avi").string()},
                       {"right", (d / "right.avi").string()},
                       {"rectify", false},
                       {"encoding", "mono8"}});
  while (!v.ended()) v.process();
  auto vl = v.outputs<kestrel::Image>("left");
  ASSERT_EQ(vl.size(), 5u);
  EXPECT_EQ(vl[4]->mat.type(), CV_8UC1);
  EXPECT_EQ(vl[4]->mat.size(), cv::Size(176, 144));
  // A video whose frames are not the calibration's size: at start.
  kestrel::vision::save_stereo_calibration(d / "rig.yml", true_rig());
  Harness vc("stereo", {{"left", (d / "left.avi").string()},
                        {"right", (d / "right.avi").string()},
                        {"calibration", (d / "rig.yml").string()}});
  EXPECT_THAT(error_of([&] { vc.process(); }),
              HasSubstr("delivers 176x144 frames, calibration '" + (d / "rig.yml").string() +
                        "' is for 672x376"));
  fs::remove_all(d);
}

}  // namespace
