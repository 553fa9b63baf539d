// The cnn node (plugins/classifiers) on the single-node harness, with the tiny models that
// tools/train_cnn.py wrote into tests/fixtures/cnn (regenerate: see tests/fixtures/cnn/README.md).
// CnnParity also runs on a freshly trained model: the ctest CnnTool.TrainTinyModel trains one
// and points KESTREL_CNN_MODELS at it.
#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/types.hpp>
#include <nlohmann/json.hpp>
#include <numeric>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;

namespace {

namespace fs = std::filesystem;

fs::path models() {
  const char* env = std::getenv("KESTREL_CNN_MODELS");
  return env && *env ? fs::path(env) : fs::path(KESTREL_SOURCE_DIR) / "tests/fixtures/cnn";
}

std::string fc_model() { return (models() / "tiny_fc8.onnx").string(); }
std::string gap_model() { return (models() / "tiny_gap.onnx").string(); }

kestrel::Image gray(const cv::Mat& m) { return kestrel::Image{m, "mono8"}; }

// The message of the Error that constructing (configure) or starting the node throws.
std::string error_of(const nlohmann::json& params, const std::vector<std::string>& unwired = {}) {
  try {
    Harness h("cnn", params);
    for (const auto& p : unwired) h.unwire(p);
    h.input("image", gray(cv::Mat(64, 64, CV_8UC1, cv::Scalar(128))));
    h.process();
  } catch (const kestrel::Error& e) {
    return e.what();
  }
  return "";
}

TEST(Cnn, PatchScoresAreASoftmaxOverTheModelsClasses) {
  Harness h("cnn", {{"model", fc_model()}});
  h.unwire("detections");
  h.unwire("mask");
  cv::Mat patch(64, 64, CV_8UC1, cv::Scalar(140));
  cv::line(patch, {0, 10}, {63, 50}, cv::Scalar(40), 2);
  h.input("image", gray(patch));
  h.process();
  // A 96x96 bgr8 image is converted to gray and resized to the model's 64x64.
  cv::Mat big;
  cv::cvtColor(patch, big, cv::COLOR_GRAY2BGR);
  cv::resize(big, big, {96, 96});
  h.input("image", kestrel::Image{big, "bgr8"});
  h.process();
  auto out = h.outputs<kestrel::vision::Classes>("classes");
  ASSERT_EQ(out.size(), 2u);
  for (const auto& c : out) {
    ASSERT_EQ(c->items.size(), 1u);
    const auto& v = c->items[0];
    ASSERT_EQ(v.scores.size(), 2u);
    EXPECT_NEAR(v.scores[0] + v.scores[1], 1.0, 1e-5);
    EXPECT_EQ(v.label, v.scores[0] >= v.scores[1] ? 0 : 1);
    EXPECT_EQ(v.name, v.label == 0 ? "crack" : "no_crack");  // kestrel.classes metadata
  }
  EXPECT_EQ(out[1]->items[0].roi, cv::Rect(0, 0, 96, 96));
  EXPECT_EQ(out[1]->frame_size, cv::Size(96, 96));
  // Resizing changes the pixels a little, the verdict not much.
  EXPECT_NEAR(out[0]->items[0].scores[0], out[1]->items[0].scores[0], 0.05);
  h.stop();
  auto m = h.metrics();
  EXPECT_EQ(m["calls"], 2);
  EXPECT_GT(m["forward_ms"].get<double>(), 0.0);
  EXPECT_TRUE(m.contains("layer_ms.net/features/conv1/Conv")) << m.dump();
  EXPECT_TRUE(m.contains("layer_ms.net/fc/Gemm")) << m.dump();
}

TEST(Cnn, ParamsOverrideTheMetadata) {
  Harness h(
      "cnn",
      {{"model", fc_model()}, {"class_names", {"yes", "no"}}, {"mean", {0}}, {"scale", 1.0 / 255}});
  h.unwire("detections");
  h.unwire("mask");
  h.input("image", gray(cv::Mat(64, 64, CV_8UC1, cv::Scalar(128))));
  h.process();
  auto c = h.outputs<kestrel::vision::Classes>("classes").at(0);
  EXPECT_TRUE(c->items[0].name == "yes" || c->items[0].name == "no") << c->items[0].name;
}

TEST(Cnn, FrameModeGivesTheCamAtFrameSizeAndItsRegions) {
  Harness h("cnn", {{"model", gap_model()}, {"mode", "frame"}, {"cam_threshold", 0.0}});
  cv::Mat frame(120, 160, CV_8UC1, cv::Scalar(128));
  cv::line(frame, {10, 60}, {150, 60}, cv::Scalar(60), 2);  // rows 59..61 or so
  cv::Mat speckle = frame.clone();
  cv::rectangle(speckle, {40, 20, 3, 3}, cv::Scalar(40), cv::FILLED);  // 9 px: under min_blob
  h.input("image", gray(speckle));
  h.process();
  auto dets = h.outputs<kestrel::Detections>("detections");
  auto masks = h.outputs<kestrel::Image>("mask");
  ASSERT_EQ(dets.size(), 1u);
  ASSERT_EQ(masks.size(), 1u);
  const cv::Mat& heat = dets[0]->heat_map;
  EXPECT_EQ(heat.type(), CV_32F);
  EXPECT_EQ(heat.size(), cv::Size(160, 120));
  EXPECT_EQ(dets[0]->frame_size, cv::Size(160, 120));
  double lo = 0, hi = 0;
  cv::minMaxLoc(heat, &lo, &hi);
  EXPECT_GE(lo, 0.0);
  EXPECT_LE(hi, 1.0);
  // cam_threshold 0: the whole frame is one region, and refine dark keeps exactly the line,
  // the only pixels darker than their 15x15 neighbourhood's mean by more than 12 in a group
  // of at least 30 (the 3x3 speckle is darker, but smaller).
  ASSERT_EQ(dets[0]->items.size(), 1u);
  EXPECT_EQ(dets[0]->items[0].box, cv::Rect2f(0, 0, 160, 120));
  EXPECT_EQ(dets[0]->items[0].name, "crack");
  EXPECT_NEAR(dets[0]->items[0].score, hi, 1e-6);
  const cv::Mat& mask = masks[0]->mat;
  EXPECT_EQ(masks[0]->encoding, "mono8");
  EXPECT_EQ(mask.size(), frame.size());
  cv::Mat line = frame < 100;
  EXPECT_EQ(cv::countNonZero(mask != line), 0);
  auto classes = h.outputs<kestrel::vision::Classes>("classes");
  ASSERT_EQ(classes.size(), 1u);
  EXPECT_NEAR(classes[0]->items[0].scores[0] + classes[0]->items[0].scores[1], 1.0, 1e-5);
}

TEST(Cnn, FrameModeAboveEveryProbabilityFindsNothing) {
  Harness h("cnn", {{"model", gap_model()},
                    {"mode", "frame"},
                    {"cam_threshold", 1.0},
                    {"refine", "none"},
                    {"frame_scale", 0.5}});
  h.input("image", gray(cv::Mat(64, 96, CV_8UC1, cv::Scalar(128))));
  h.process();
  auto dets = h.outputs<kestrel::Detections>("detections").at(0);
  EXPECT_EQ(dets->heat_map.size(), cv::Size(96, 64));  // the net saw 48x32, the map is full size
  EXPECT_TRUE(dets->items.empty());
  EXPECT_EQ(cv::countNonZero(h.outputs<kestrel::Image>("mask").at(0)->mat), 0);
}

TEST(Cnn, MissingModelIsNamedAtValidate) {
  auto e = error_of({{"model", "/no/such/model.onnx"}});
  EXPECT_THAT(e, HasSubstr("/no/such/model.onnx"));
}

TEST(Cnn, GarbageModelIsNamedAtConfigure) {
  auto dir = kestrel::test::scratch_dir("cnn_garbage");
  const auto file = dir / "garbage.onnx";
  std::ofstream(file) << "this is not an ONNX model\n";
  try {
    Harness h("cnn", {{"model", file.string()}});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("cnn '"));
    EXPECT_THAT(e.what(), HasSubstr("'" + file.string() + "' is not an ONNX model"));
  }
  // A file cut short is not one either.
  std::ifstream in(fc_model(), std::ios::binary);
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  std::ofstream(dir / "cut.onnx", std::ios::binary) << bytes.substr(0, bytes.size() / 2);
  EXPECT_THAT(error_of({{"model", (dir / "cut.onnx").string()}}),
              HasSubstr("is not an ONNX model"));
}

TEST(Cnn, InputSizeTheModelDoesNotTakeIsNamedAtStart) {
  auto e = error_of({{"model", fc_model()}, {"input_size", {32, 32}}}, {"detections", "mask"});
  EXPECT_THAT(e, HasSubstr("cnn '"));
  EXPECT_THAT(e, HasSubstr("model '" + fc_model() + "' does not take a 32x32 input"));
  EXPECT_THAT(error_of({{"model", fc_model()}, {"input_size", {64}}}),
              HasSubstr("input_size must be [width, height]"));
}

TEST(Cnn, CamFromAModelWithoutGapHeadIsNamedAtStart) {
  auto e = error_of({{"model", fc_model()}, {"mode", "frame"}});
  EXPECT_THAT(e, HasSubstr("model '" + fc_model() + "' has no GAP head for mode frame"));
}

TEST(Cnn, OtherBadSetupsAreNamed) {
  EXPECT_THAT(error_of({{"model", fc_model()}}),  // patch mode has no mask
              HasSubstr("outputs detections and mask come from mode frame only"));
  EXPECT_THAT(error_of({{"model", gap_model()}, {"mode", "frame"}, {"target_class", "cat"}}),
              HasSubstr("target_class 'cat' is not a class of model"));
  EXPECT_THAT(
      error_of({{"model", fc_model()}, {"class_names", {"a", "b", "c"}}}, {"detections", "mask"}),
      HasSubstr("has 2 outputs, 3 class names were given"));
  Harness h("cnn", {{"model", fc_model()}});
  h.unwire("detections");
  h.unwire("mask");
  h.input("image", kestrel::Image{cv::Mat(8, 8, CV_32F), "f32"});
  EXPECT_THROW(h.process(), kestrel::Error);
}

// tools/train_cnn.py --export-reference: the same PNGs through cv::dnn (this node) and
// PyTorch agree to 1e-4 per class probability, patch by patch and on a whole frame.
TEST(CnnParity, OnnxInCvDnnMatchesPyTorch) {
  const fs::path ref_dir = models() / "reference";
  std::ifstream in(ref_dir / "reference.json");
  ASSERT_TRUE(in) << (ref_dir / "reference.json");
  const auto ref = nlohmann::json::parse(in);
  int checked = 0;
  for (const auto& [file, expected] : ref["models"].items()) {
    const std::string model = (models() / file).string();
    Harness patch("cnn", {{"model", model}});
    patch.unwire("detections");
    patch.unwire("mask");
    for (const auto& name : ref["patches"]) {
      cv::Mat img = cv::imread((ref_dir / name.get<std::string>()).string(), cv::IMREAD_GRAYSCALE);
      ASSERT_FALSE(img.empty()) << name;
      patch.input("image", gray(img));
      patch.process();
    }
    auto out = patch.outputs<kestrel::vision::Classes>("classes");
    ASSERT_EQ(out.size(), expected["patch_prob"].size()) << file;
    for (std::size_t i = 0; i < out.size(); ++i) {
      const auto& p = expected["patch_prob"][i];
      ASSERT_EQ(out[i]->items[0].scores.size(), p.size());
      for (std::size_t c = 0; c < p.size(); ++c) {
        EXPECT_NEAR(out[i]->items[0].scores[c], p[c].get<double>(), 1e-4) << file << " " << i;
        ++checked;
      }
    }
    if (!expected.contains("frame_prob")) continue;
    cv::Mat frame =
        cv::imread((ref_dir / ref["frame"].get<std::string>()).string(), cv::IMREAD_GRAYSCALE);
    Harness whole("cnn", {{"model", model}, {"mode", "frame"}});
    whole.input("image", gray(frame));
    whole.process();
    const auto& got = whole.outputs<kestrel::vision::Classes>("classes").at(0)->items[0].scores;
    for (std::size_t c = 0; c < got.size(); ++c) {
      EXPECT_NEAR(got[c], expected["frame_prob"][c].get<double>(), 1e-4) << file << " frame";
      ++checked;
    }
    EXPECT_EQ(whole.outputs<kestrel::Detections>("detections").at(0)->heat_map.size(),
              frame.size());
  }
  EXPECT_GE(checked, 8);
}

}  // namespace
