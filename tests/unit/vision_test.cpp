// plugins/common (kestrel_vision): grid layout, centroid-contour distance, the GLVQ model.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <kestrel/error.hpp>
#include <kestrel/vision/ccd.hpp>
#include <kestrel/vision/floor_scene.hpp>
#include <kestrel/vision/glvq_model.hpp>
#include <kestrel/vision/grid.hpp>
#include <kestrel/vision/random.hpp>
#include <numeric>
#include <opencv2/imgproc.hpp>

#include "test_util.hpp"

namespace kv = kestrel::vision;
namespace fs = std::filesystem;
using testing::HasSubstr;

namespace {

TEST(GridLayout, NineteenWindowsOnThePapersFrame) {
  auto w = kv::grid_layout({176, 144}, 70, 2);
  ASSERT_EQ(w.size(), 19u);
  const int expected[19][3] = {{53, 37, 0}, {80, 37, 1}, {66, 19, 1},  {40, 19, 1}, {27, 37, 1},
                               {40, 56, 1}, {66, 56, 1}, {106, 37, 2}, {93, 19, 2}, {80, 0, 2},
                               {53, 0, 2},  {27, 0, 2},  {13, 19, 2},  {0, 37, 2},  {13, 56, 2},
                               {27, 74, 2}, {53, 74, 2}, {80, 74, 2},  {93, 56, 2}};
  for (int i = 0; i < 19; ++i) {
    EXPECT_EQ(w[i].box, cv::Rect(expected[i][0], expected[i][1], 70, 70)) << i;
    EXPECT_EQ(w[i].level, expected[i][2]) << i;
    EXPECT_EQ(w[i].box & cv::Rect(0, 0, 176, 144), w[i].box)
        << "window " << i << " leaves the frame";
  }
  EXPECT_EQ(kv::grid_layout({176, 144}, 70, 0).size(), 1u);
  EXPECT_EQ(kv::grid_layout({640, 480}, 70, 3).size(), 37u);  // 1 + 6 + 12 + 18
  EXPECT_THROW(kv::grid_layout({60, 144}, 70, 2), std::invalid_argument);
}

TEST(Ccd, CircleAroundTheFixedPointIsItsRadiusEverywhere) {
  cv::Mat mask = cv::Mat::zeros(70, 70, CV_8UC1);
  cv::circle(mask, {35, 35}, 20, cv::Scalar(255), cv::FILLED);
  std::vector<float> f(360);
  auto blob = kv::ccd(mask, {35, 35}, 360, kv::CcdNorm::kNone, f.data());
  ASSERT_TRUE(blob);
  EXPECT_EQ(blob->box, cv::Rect(15, 15, 41, 41));
  // The contour is the disc's outermost pixels: within a pixel of the radius.
  for (int k = 0; k < 360; ++k) EXPECT_NEAR(f[k], 19.5f, 0.75f) << "degree " << k;
}

TEST(Ccd, DirectionsAreCounterClockwiseFromPlusX) {
  // A bar to the right of the fixed point and one above it (screen up = 90 degrees).
  cv::Mat mask = cv::Mat::zeros(70, 70, CV_8UC1);
  cv::rectangle(mask, cv::Rect(35, 33, 30, 5), cv::Scalar(255), cv::FILLED);  // x 35..64
  cv::rectangle(mask, cv::Rect(33, 10, 5, 26), cv::Scalar(255), cv::FILLED);  // y 10..35
  std::vector<float> f(360);
  kv::ccd(mask, {35, 35}, 360, kv::CcdNorm::kNone, f.data());
  EXPECT_NEAR(f[0], 29.0f, 0.1f);   // to x = 64
  EXPECT_NEAR(f[90], 25.0f, 0.1f);  // to y = 10
  EXPECT_LT(f[180], 3.0f);
  EXPECT_LT(f[270], 3.0f);
}

TEST(Ccd, EmptyWindowIsAllZeroAndNormalisationScales) {
  cv::Mat empty = cv::Mat::zeros(70, 70, CV_8UC1);
  std::vector<float> f(360, 7.0f);
  EXPECT_FALSE(kv::ccd(empty, {35, 35}, 360, kv::CcdNorm::kWindow, f.data()));
  EXPECT_EQ(std::accumulate(f.begin(), f.end(), 0.0f), 0.0f);

  cv::Mat mask = cv::Mat::zeros(70, 70, CV_8UC1);
  cv::circle(mask, {35, 35}, 20, cv::Scalar(255), cv::FILLED);
  kv::ccd(mask, {35, 35}, 360, kv::CcdNorm::kMax, f.data());
  EXPECT_FLOAT_EQ(*std::max_element(f.begin(), f.end()), 1.0f);
  kv::ccd(mask, {35, 35}, 360, kv::CcdNorm::kWindow, f.data());
  EXPECT_NEAR(f[45], 20.0 / std::hypot(35.0, 35.0), 0.02);  // farthest corner (69, 69)
}

TEST(Ccd, AlignMaxPutsTheFarthestDirectionFirst) {
  cv::Mat mask = cv::Mat::zeros(70, 70, CV_8UC1);
  cv::circle(mask, {35, 35}, 12, cv::Scalar(255), cv::FILLED);
  cv::rectangle(mask, cv::Rect(33, 35, 5, 30), cv::Scalar(255), cv::FILLED);  // a tail, down
  std::vector<float> plain(360), aligned(360);
  kv::ccd(mask, {35, 35}, 360, kv::CcdNorm::kNone, plain.data());
  kv::ccd(mask, {35, 35}, 360, kv::CcdNorm::kNone, aligned.data(), false, true);
  int peak = int(std::max_element(plain.begin(), plain.end()) - plain.begin());
  EXPECT_NEAR(peak, 270, 5);  // screen down (a corner of the tail's end)
  for (int k = 0; k < 360; ++k) EXPECT_EQ(aligned[k], plain[(k + peak) % 360]) << k;
}

TEST(Ccd, MainBlobIsTheOneHoldingTheFixedPoint) {
  cv::Mat mask = cv::Mat::zeros(70, 70, CV_8UC1);
  cv::circle(mask, {35, 35}, 6, cv::Scalar(255), cv::FILLED);
  cv::rectangle(mask, cv::Rect(0, 50, 70, 20), cv::Scalar(255), cv::FILLED);  // larger
  EXPECT_EQ(kv::main_blob(mask, cv::Point2f(35, 35))->box, cv::Rect(29, 29, 13, 13));
  EXPECT_EQ(kv::main_blob(mask)->box, cv::Rect(0, 50, 70, 20));
}

// Two Gaussian clusters per class in 6-D, classes apart along the first axis.
void clusters(Eigen::MatrixXf& x, std::vector<int>& y, std::uint64_t seed) {
  kv::SplitMix64 rng(seed);
  const int n = 200;
  x.resize(6, n);
  y.resize(n);
  for (int i = 0; i < n; ++i) {
    int c = i % 2;
    for (int d = 0; d < 6; ++d) x(d, i) = float(rng.normal() * 0.3);
    x(0, i) += c ? 2.0f : -2.0f;
    x(1, i) += (i / 2) % 2 ? 1.0f : -1.0f;
    y[i] = c;
  }
}

TEST(GlvqModel, TrainsClassifiesAndRoundTripsThroughItsFile) {
  Eigen::MatrixXf x;
  std::vector<int> y;
  clusters(x, y, 5);
  kv::GlvqTraining s;
  s.components = 3;
  s.prototypes_per_class = 2;
  s.epochs = 20;
  s.learning_rate = 1.0;
  auto m = kv::train_glvq(x, y, {"a", "b"}, s);
  EXPECT_EQ(m.components(), 3);
  EXPECT_EQ(m.feature_dim(), 6);
  EXPECT_EQ(m.prototypes.rows(), 4);
  EXPECT_GE(m.eigenvalues(0), m.eigenvalues(1));
  EXPECT_NEAR(std::abs(m.basis(0, 0)), 1.0f, 0.05f);  // the class axis carries the variance
  Eigen::MatrixXf z = m.project(x, 3);
  int hits = 0;
  for (int i = 0; i < x.cols(); ++i) {
    auto v = m.classify(z.col(i));
    hits += v.label == y[std::size_t(i)];
    EXPECT_LE(v.mu, 0.0f);
    EXPECT_GE(v.mu, -1.0f);
  }
  EXPECT_EQ(hits, 200);
  EXPECT_EQ(m.training["train_accuracy"], 1.0);

  fs::path dir = fs::temp_directory_path() / "kestrel_vision_test";
  fs::create_directories(dir);
  m.save(dir / "m.json");
  auto back = kv::GlvqModel::load(dir / "m.json");
  EXPECT_EQ(back.classes, m.classes);
  EXPECT_EQ(back.prototype_labels, m.prototype_labels);
  EXPECT_EQ(back.basis, m.basis);
  EXPECT_EQ(back.prototypes, m.prototypes);
  EXPECT_EQ(back.mean, m.mean);
  EXPECT_FALSE(fs::exists(dir / "m.json.tmp"));

  // The same data and seed: the same bytes; another seed: another model.
  kv::train_glvq(x, y, {"a", "b"}, s).save(dir / "again.json");
  auto bytes = [](const fs::path& f) {
    std::ifstream in(f, std::ios::binary);
    return std::string(std::istreambuf_iterator<char>(in), {});
  };
  EXPECT_EQ(bytes(dir / "m.json"), bytes(dir / "again.json"));
  s.seed = 2;
  kv::train_glvq(x, y, {"a", "b"}, s).save(dir / "other.json");
  EXPECT_NE(bytes(dir / "m.json"), bytes(dir / "other.json"));
  fs::remove_all(dir);
}

TEST(GlvqModel, BadFilesAreNamedWithWhatIsWrong) {
  fs::path dir = fs::temp_directory_path() / "kestrel_vision_bad";
  fs::create_directories(dir);
  auto write = [&](const std::string& name, const std::string& text) {
    std::ofstream(dir / name) << text;
    return dir / name;
  };
  auto message = [](const fs::path& f) {
    try {
      kv::GlvqModel::load(f);
    } catch (const kestrel::Error& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_THAT(message(dir / "missing.json"), HasSubstr("missing.json': cannot be read"));
  EXPECT_THAT(message(write("text.json", "not json")), HasSubstr("not JSON"));
  EXPECT_THAT(message(write("fmt.json", R"({"format": "other"})")),
              HasSubstr("/format: expected \"kestrel.glvq_model\""));
  EXPECT_THAT(message(write("shape.json", R"({"format": "kestrel.glvq_model", "version": 1,
      "classes": ["a", "b"], "feature_dim": 2, "components": 1,
      "pca": {"mean": {"shape": [3], "float32le_base64": ""}}})")),
              HasSubstr("/pca/mean: shape [3], expected [2]"));
  EXPECT_THAT(message(write("b64.json", R"({"format": "kestrel.glvq_model", "version": 1,
      "classes": ["a", "b"], "feature_dim": 1, "components": 1,
      "pca": {"mean": {"shape": [1], "float32le_base64": "!!!!"}}})")),
              HasSubstr("/pca/mean/float32le_base64: not base64"));
  fs::remove_all(dir);
}

TEST(FloorScene, SameSeedSameFloorAndTheCapIsWhereItsBoxSays) {
  kv::SceneSettings s;
  s.world_m = 4;
  s.seed = 3;
  kv::FloorScene a(s), b(s);
  cv::RNG r1(1), r2(1);
  kv::CapPose cap{{0.1, -0.05}, 0.7};
  cv::Mat fa = a.render({0, 0}, {176, 144}, &cap, 1.0, 4.0, r1);
  cv::Mat fb = b.render({0, 0}, {176, 144}, &cap, 1.0, 4.0, r2);
  EXPECT_EQ(cv::norm(fa, fb, cv::NORM_INF), 0.0);
  cv::Rect2f box = a.cap_box({0, 0}, {176, 144}, cap);
  cv::Point2f c(box.x + box.width / 2, box.y + box.height / 2);
  // Crown centre at 88 + 0.1 m * ppm, 72 - 0.05 m * ppm; the visor shifts the box's centre.
  EXPECT_NEAR(c.x, 88 + 0.1 * s.pixels_per_metre, 8);
  EXPECT_NEAR(c.y, 72 - 0.05 * s.pixels_per_metre, 8);
  cv::Mat gray;
  cv::cvtColor(fa, gray, cv::COLOR_BGR2GRAY);
  EXPECT_LT(gray.at<std::uint8_t>(int(72 - 0.05 * s.pixels_per_metre) + 4,
                                  int(88 + 0.1 * s.pixels_per_metre) + 4),
            90);  // on the crown
}

}  // namespace
