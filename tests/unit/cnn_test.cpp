// The cnn node (plugins/classifiers) on the single-node harness, with the tiny models that
// tools/train_cnn.py wrote into tests/fixtures/cnn (regenerate: see tests/fixtures/cnn/README.md).
// CnnParity also runs on a freshly trained model: the ctest CnnTool.TrainTinyModel trains one
// and points KESTREL_CNN_MODELS at it.
#include <gtest/gtest.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/conv2d.hpp>
#include <kestrel/vision/types.hpp>
#include <map>
#include <nlohmann/json.hpp>
#include <numeric>
#include <opencv2/dnn.hpp>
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

TEST(Cnn, InputSizeTheModelDoesNotTakeIsNamed) {
  // The fc model is exported with a fixed 64x64 input: its graph's input shape says so, and
  // configure (validate time) names both sizes.
  auto e = error_of({{"model", fc_model()}, {"input_size", {28, 28}}}, {"detections", "mask"});
  EXPECT_THAT(e, HasSubstr("cnn '"));
  EXPECT_THAT(e, HasSubstr("model '" + fc_model() + "' takes 64x64 inputs, input_size is 28x28"));
  try {
    Harness h("cnn", {{"model", fc_model()}, {"input_size", {32, 28}}});
    FAIL() << "no throw at configure";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("takes 64x64 inputs, input_size is 32x28"));
  }
  // The shipped crack model (the GAP variant) takes any height and width: 28x28 runs.
  const std::string shipped =
      (fs::path(KESTREL_SOURCE_DIR) / "graphs/models/crack_cnn.onnx").string();
  Harness h("cnn", {{"model", shipped}, {"input_size", {28, 28}}});
  h.unwire("detections");
  h.unwire("mask");
  h.input("image", gray(cv::Mat(28, 28, CV_8UC1, cv::Scalar(128))));
  h.process();
  EXPECT_EQ(h.outputs<kestrel::vision::Classes>("classes").at(0)->items.at(0).scores.size(), 2u);
  EXPECT_THAT(error_of({{"model", fc_model()}, {"input_size", {64}}}),
              HasSubstr("input_size must be [width, height]"));
}

TEST(Cnn, CamFromAModelWithoutGapHeadIsNamedAtStart) {
  auto e = error_of({{"model", fc_model()}, {"mode", "frame"}});
  EXPECT_THAT(e, HasSubstr("model '" + fc_model() + "' has no GAP head for mode frame"));
}

TEST(Cnn, OtherBadSetupsAreNamed) {
  EXPECT_THAT(error_of({{"model", fc_model()}}),  // patch mode has no mask
              HasSubstr("output mask comes from mode frame only"));
  EXPECT_THAT(error_of({{"model", fc_model()}, {"target_class", "cat"}}, {"mask"}),
              HasSubstr("target_class 'cat' is not a class of model"));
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

// One frame's region proposals: patches cut from a frame, each with its roi.
kestrel::vision::Patches proposals(const std::vector<cv::Mat>& images, cv::Size frame) {
  kestrel::vision::Patches p;
  p.frame_size = frame;
  for (std::size_t i = 0; i < images.size(); ++i) {
    p.images.push_back(images[i]);
    p.rois.emplace_back(int(10 + 70 * i), int(5 + 3 * i), images[i].cols, images[i].rows);
  }
  return p;
}

std::vector<cv::Mat> toy_patches(int side) {
  std::vector<cv::Mat> v;
  for (int i = 0; i < 5; ++i) {
    cv::Mat m(side, side, CV_8UC1, cv::Scalar(120 + 10 * i));
    if (i % 2) cv::line(m, {0, 2 * i}, {side - 1, side - 3 * i}, cv::Scalar(30), 2);
    if (i == 4) cv::circle(m, {side / 2, side / 2}, side / 3, cv::Scalar(230), 2);
    v.push_back(m);
  }
  return v;
}

// Patches in, one batched forward: the same scores as one image at a time, one verdict per
// patch with its roi, and the target-class patches as detections, best first.
TEST(CnnPatches, OneBatchGivesEachPatchsVerdictAndTheTargetsAsDetections) {
  const auto patches = toy_patches(64);
  Harness single("cnn", {{"model", fc_model()}});
  single.unwire("detections");
  single.unwire("mask");
  for (const auto& m : patches) {
    single.input("image", gray(m));
    single.process();
  }
  const auto one_by_one = single.outputs<kestrel::vision::Classes>("classes");
  ASSERT_EQ(one_by_one.size(), patches.size());
  std::size_t seen = 0;
  for (const std::string target : {"crack", "no_crack"}) {
    Harness h("cnn", {{"model", fc_model()}, {"target_class", target}});
    h.unwire("mask");
    h.input("patches", proposals(patches, {400, 120}));
    h.process();
    auto classes = h.outputs<kestrel::vision::Classes>("classes").at(0);
    auto dets = h.outputs<kestrel::Detections>("detections").at(0);
    ASSERT_EQ(classes->items.size(), patches.size());
    EXPECT_EQ(classes->frame_size, cv::Size(400, 120));
    EXPECT_EQ(dets->frame_size, cv::Size(400, 120));
    EXPECT_TRUE(dets->heat_map.empty());
    std::vector<cv::Rect2f> want;
    for (std::size_t i = 0; i < patches.size(); ++i) {
      const auto& c = classes->items[i];
      EXPECT_EQ(c.roi, cv::Rect(int(10 + 70 * i), int(5 + 3 * i), 64, 64));
      ASSERT_EQ(c.scores.size(), 2u);
      for (std::size_t k = 0; k < 2; ++k) {
        EXPECT_NEAR(c.scores[k], one_by_one[i]->items[0].scores[k], 1e-5) << i;
      }
      if (c.name == target) want.push_back(cv::Rect2f(c.roi));
    }
    ASSERT_EQ(dets->items.size(), want.size()) << target;
    seen += want.size();
    for (std::size_t j = 0; j < dets->items.size(); ++j) {
      const auto& d = dets->items[j];
      EXPECT_EQ(d.name, target);
      EXPECT_NE(std::find(want.begin(), want.end(), d.box), want.end());
      if (j) {
        EXPECT_GE(dets->items[j - 1].score, d.score);
      }
      // The score is that patch's probability of the target class.
      for (const auto& c : classes->items) {
        if (cv::Rect2f(c.roi) == d.box) {
          EXPECT_NEAR(d.score, c.scores[std::size_t(d.label)], 1e-6);
        }
      }
    }
    h.stop();
    auto m = h.metrics();
    EXPECT_EQ(m["calls"], 1);  // one forward pass for the five
    EXPECT_NEAR(m["items"].get<double>(), 5.0, 1e-9);
    EXPECT_NEAR(m["forward_ms_per_item"].get<double>() * 5, m["forward_ms"].get<double>(), 1e-9);
    EXPECT_TRUE(m.contains("layer_ms_per_item.net/fc/Gemm")) << m.dump();
  }
  EXPECT_EQ(seen, patches.size());  // every patch is one class or the other
}

TEST(CnnPatches, PatchesOfOtherSizesAndEncodingsAreConverted) {
  auto patches = toy_patches(64);
  std::vector<cv::Mat> mixed;
  for (std::size_t i = 0; i < patches.size(); ++i) {
    cv::Mat m;
    cv::resize(patches[i], m, {96, 96});
    mixed.push_back(m);
  }
  Harness h("cnn", {{"model", fc_model()}});
  h.unwire("mask");
  h.unwire("detections");
  h.input("patches", proposals(patches, {400, 120}));
  h.process();
  h.input("patches", proposals(mixed, {400, 120}));
  h.process();
  auto p = proposals(mixed, {400, 120});
  p.encoding = "bgr8";
  for (auto& m : p.images) cv::cvtColor(cv::Mat(m), m, cv::COLOR_GRAY2BGR);
  h.input("patches", p);
  h.process();
  auto out = h.outputs<kestrel::vision::Classes>("classes");
  ASSERT_EQ(out.size(), 3u);
  for (std::size_t i = 0; i < patches.size(); ++i) {
    // Resizing changes the pixels a little, the verdict not much; gray from bgr is exact.
    EXPECT_NEAR(out[1]->items[i].scores[0], out[0]->items[i].scores[0], 0.05) << i;
    EXPECT_NEAR(out[2]->items[i].scores[0], out[1]->items[i].scores[0], 1e-5) << i;
    EXPECT_EQ(out[1]->items[i].roi.size(), cv::Size(96, 96));
  }
}

TEST(CnnPatches, AnEmptyPacketGivesEmptyOutputsWithoutRunningTheNet) {
  Harness h("cnn", {{"model", fc_model()}});
  h.unwire("mask");
  h.input("patches", proposals({}, {320, 240}));
  h.process();
  auto classes = h.outputs<kestrel::vision::Classes>("classes");
  auto dets = h.outputs<kestrel::Detections>("detections");
  ASSERT_EQ(classes.size(), 1u);
  ASSERT_EQ(dets.size(), 1u);
  EXPECT_TRUE(classes[0]->items.empty());
  EXPECT_TRUE(dets[0]->items.empty());
  EXPECT_EQ(dets[0]->frame_size, cv::Size(320, 240));
  h.stop();
  EXPECT_FALSE(h.metrics().contains("calls"));  // no forward pass, nothing to report
}

TEST(CnnPatches, BothOrNeitherInputIsNamed) {
  auto e = [](bool image, bool patches) {
    try {
      Harness h("cnn", {{"model", fc_model()}});
      h.unwire("mask");
      if (image) h.input("image", gray(cv::Mat(64, 64, CV_8UC1, cv::Scalar(128))));
      if (patches) h.input("patches", proposals(toy_patches(64), {400, 120}));
      h.process();
    } catch (const kestrel::Error& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_THAT(e(true, true), HasSubstr("cnn 'cnn': inputs image and patches are both wired"));
  EXPECT_THAT(e(false, false), HasSubstr("cnn 'cnn': neither input image nor patches is wired"));
  EXPECT_EQ(e(true, false), "");
  EXPECT_EQ(e(false, true), "");
  // Frame mode's CAM needs a whole frame.
  Harness h("cnn", {{"model", gap_model()}, {"mode", "frame"}});
  h.input("patches", proposals(toy_patches(64), {400, 120}));
  EXPECT_THAT(
      [&] {
        try {
          h.process();
        } catch (const kestrel::Error& e) {
          return std::string(e.what());
        }
        return std::string();
      }(),
      HasSubstr("mode frame takes an image, not patches"));
}

// In a graph: crop's Patches into `patches`, and the wiring errors at run time naming the node.
std::string crack_graph(const std::string& cnn_inputs) {
  return R"({"name": "g", "executor": {"kind": "sequential"}, "nodes": [
    {"id": "cam", "type": "synthetic_crack",
     "params": {"count": 3, "width": 96, "height": 64, "encoding": "mono8"}},
    {"id": "crop", "type": "crop", "inputs": {"image": "cam.image"}},
    {"id": "cnn", "type": "cnn", "inputs": )" +
         cnn_inputs + R"(, "params": {"model": ")" + fc_model() + R"("}}]})";
}

TEST(CnnGraph, CropsPatchesAreClassifiedInTheGraph) {
  auto p = kestrel::test::load(crack_graph(R"({"patches": "crop.patches"})"));
  kestrel::test::Collector classes, dets;
  p->tap("cnn.classes", classes.fn());
  p->tap("cnn.detections", dets.fn());
  auto r = p->run({});
  ASSERT_TRUE(r.ok) << r.error;
  ASSERT_EQ(classes.packets.size(), 3u);
  ASSERT_EQ(dets.packets.size(), 3u);
  for (const auto& pk : classes.packets) {
    auto c = pk.as<kestrel::vision::Classes>();
    ASSERT_EQ(c->items.size(), 1u);  // crop without rois: the whole frame, resized to 64x64
    EXPECT_EQ(c->items[0].roi, cv::Rect(0, 0, 96, 64));
    EXPECT_EQ(c->frame_size, cv::Size(96, 64));
  }
}

TEST(CnnGraph, BothOrNeitherInputFailsTheRunNamingTheNode) {
  auto both =
      kestrel::test::load(crack_graph(R"({"image": "cam.image", "patches": "crop.patches"})"));
  auto r = both->run({});
  EXPECT_FALSE(r.ok);
  EXPECT_THAT(r.error, HasSubstr("cnn 'cnn': inputs image and patches are both wired"));
  auto neither = kestrel::test::load(crack_graph("{}"));
  r = neither->run({});
  EXPECT_FALSE(r.ok);
  EXPECT_THAT(r.error, HasSubstr("cnn 'cnn': neither input image nor patches is wired"));
}

// The circle-target models (train_cnn.py --arch circle, selective kernels): those that
// CnnTool.TrainCircleModel trains (KESTREL_CNN_CIRCLE is their name prefix in
// KESTREL_CNN_MODELS), else the shipped graphs/models/circle_cnn_k*.onnx. The parity test needs
// the trainer's reference outputs, so it runs on the trained ones only.
std::string circle_prefix() {
  const char* env = std::getenv("KESTREL_CNN_CIRCLE");
  return env ? env : "";
}
fs::path circle_model(int kernels) {
  const bool trained = !circle_prefix().empty();
  return (trained ? models() : fs::path(KESTREL_SOURCE_DIR) / "graphs/models") /
         ((trained ? circle_prefix() : std::string("circle_cnn")) + "_k" + std::to_string(kernels) +
          ".onnx");
}

// The layer of `net` that the ONNX node `name` became (cv::dnn may prefix "onnx_node!").
cv::Ptr<cv::dnn::Layer> onnx_layer(cv::dnn::Net& net, const std::string& name) {
  for (const auto& l : net.getLayerNames()) {
    if (l == name || l == "onnx_node!" + name) return net.getLayer(net.getLayerId(l));
  }
  return nullptr;
}

TEST(CnnCircle, KeptKernelModelsAreSlicedNotZeroed) {
  for (int k : {10, 4, 3}) {
    const auto file = circle_model(k);
    cv::dnn::Net net = cv::dnn::readNetFromONNX(file.string());
    cv::Ptr<cv::dnn::Layer> conv = onnx_layer(net, "conv");
    ASSERT_TRUE(conv) << file;
    EXPECT_EQ(conv->type, "Convolution");
    ASSERT_EQ(conv->blobs.at(0).dims, 4);
    EXPECT_EQ(conv->blobs[0].size[0], k) << file;  // out x in x 7 x 7
    EXPECT_EQ(conv->blobs[0].size[1], 1);
    EXPECT_EQ(conv->blobs[0].size[2], 7);
    // The hidden layer takes k maps of 11x11 after the pooling.
    cv::Ptr<cv::dnn::Layer> fc = onnx_layer(net, "fc");
    ASSERT_TRUE(fc) << file;
    EXPECT_EQ(fc->blobs.at(0).size[0], 64);
    EXPECT_EQ(fc->blobs[0].size[1], k * 11 * 11) << file;
  }
}

// The reference patches in one Patches packet (one batched forward pass) against PyTorch,
// per model; the layer metrics per patch are named after the trainer's modules.
TEST(CnnCircle, PatchesThroughCvDnnMatchPyTorchInOneBatch) {
  if (circle_prefix().empty()) GTEST_SKIP() << "KESTREL_CNN_CIRCLE is not set";
  const fs::path ref_dir = models() / "reference";
  std::ifstream in(ref_dir / "reference.json");
  ASSERT_TRUE(in) << (ref_dir / "reference.json");
  const auto ref = nlohmann::json::parse(in);
  std::vector<cv::Mat> images;
  for (const auto& name : ref["patches"]) {
    images.push_back(
        cv::imread((ref_dir / name.get<std::string>()).string(), cv::IMREAD_GRAYSCALE));
    ASSERT_FALSE(images.back().empty()) << name;
  }
  ASSERT_GE(images.size(), 3u);
  int checked = 0;
  for (int k : {10, 4, 3}) {
    const std::string file = circle_prefix() + "_k" + std::to_string(k) + ".onnx";
    const auto& expected = ref["models"][file]["patch_prob"];
    ASSERT_EQ(expected.size(), images.size()) << file;
    Harness h("cnn", {{"model", (models() / file).string()}, {"target_class", "target"}});
    h.unwire("mask");
    h.input("patches", proposals(images, {640, 480}));
    h.process();
    auto classes = h.outputs<kestrel::vision::Classes>("classes").at(0);
    auto dets = h.outputs<kestrel::Detections>("detections").at(0);
    ASSERT_EQ(classes->items.size(), images.size());
    std::size_t targets = 0;
    for (std::size_t i = 0; i < images.size(); ++i) {
      const auto& c = classes->items[i];
      ASSERT_EQ(c.scores.size(), 2u);
      for (std::size_t j = 0; j < 2; ++j) {
        EXPECT_NEAR(c.scores[j], expected[i][j].get<double>(), 1e-4) << file << " " << i;
        ++checked;
      }
      EXPECT_EQ(c.name, c.label == 0 ? "other" : "target");  // sorted folder names
      if (c.name == "target") {
        ++targets;
        EXPECT_TRUE(std::any_of(dets->items.begin(), dets->items.end(),
                                [&](const auto& d) { return d.box == cv::Rect2f(c.roi); }));
      }
    }
    EXPECT_EQ(dets->items.size(), targets);
    h.stop();
    auto m = h.metrics();
    EXPECT_EQ(m["calls"], 1);
    EXPECT_NEAR(m["items"].get<double>(), double(images.size()), 1e-9);
    for (const char* layer : {"conv", "fc", "out"}) {
      EXPECT_TRUE(m.contains(std::string("layer_ms_per_item.") + layer)) << m.dump();
    }
  }
  EXPECT_GE(checked, 18);
}

// Table 2.8's convolution and fully connected times per proposal, as the node reports them:
// printed, not asserted (a loaded CI machine times anything).
TEST(CnnCircle, LayerTimesPerProposalAreReported) {
  std::vector<cv::Mat> images;
  for (int i = 0; i < 20; ++i) {
    cv::Mat m(28, 28, CV_8UC1, cv::Scalar(100 + 5 * i));
    cv::circle(m, {14, 14}, 4 + i % 6, cv::Scalar(20), 2);
    images.push_back(m);
  }
  for (int k : {10, 4, 3}) {
    const std::string file = circle_model(k).filename().string();
    Harness h("cnn", {{"model", circle_model(k).string()}, {"target_class", "target"}});
    h.unwire("mask");
    for (int call = 0; call < 30; ++call) {
      h.input("patches", proposals(images, {640, 480}));
      h.process();
    }
    h.stop();
    auto m = h.metrics();
    const double conv = m.value("layer_ms_per_item.conv", 0.0) +
                        m.value("layer_ms_per_item.conv_relu", 0.0) +
                        m.value("layer_ms_per_item.pool", 0.0);
    const double fc = m.value("layer_ms_per_item.fc", 0.0) +
                      m.value("layer_ms_per_item.fc_sigmoid", 0.0) +
                      m.value("layer_ms_per_item.out", 0.0);
    EXPECT_NEAR(m["items"].get<double>(), 20.0, 1e-9);
    std::printf(
        "%s: %d kernels, 20 patches per forward: %.4f ms per patch (conv+relu+pool "
        "%.4f, fc+sigmoid+out %.4f), %.3f ms per forward\n",
        file.c_str(), k, m["forward_ms_per_item"].get<double>(), conv, fc,
        m["forward_ms"].get<double>());
  }
}

TEST(CnnCircle, ACrackSizedInputSizeIsNamed) {
  const std::string file = circle_model(3).string();
  EXPECT_THAT(error_of({{"model", file}, {"input_size", {64, 64}}}, {"detections", "mask"}),
              HasSubstr("model '" + file + "' takes 28x28 inputs, input_size is 64x64"));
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

// ---- the direct convolution (kestrel/vision/conv2d.hpp) and the node's use of it ----------

TEST(DirectConv2d, AHandComputedCaseWithPaddingAndBias) {
  // 1..9 in a 3x3, padded by 1 all round; the kernel [[1, 0], [0, -1]] takes the pixel up and
  // left minus the pixel itself, plus 0.5.
  kestrel::vision::Conv2dShape s;
  s.kernel_h = s.kernel_w = 2;
  s.pad_top = s.pad_left = s.pad_bottom = s.pad_right = 1;
  kestrel::vision::DirectConv2d conv(s, {1, 0, 0, -1}, {0.5f});
  const std::vector<float> in{1, 2, 3, 4, 5, 6, 7, 8, 9};
  ASSERT_EQ(conv.out_height(3), 4);
  ASSERT_EQ(conv.out_width(3), 4);
  std::vector<float> out(16, 99.0f);
  conv.run(in.data(), 1, 3, 3, out.data(), false);
  const std::vector<float> expected{-0.5f, -1.5f, -2.5f, 0.5f, -3.5f, -3.5f, -3.5f, 3.5f,
                                    -6.5f, -3.5f, -3.5f, 6.5f, 0.5f,  7.5f,  8.5f,  9.5f};
  for (std::size_t i = 0; i < 16; ++i) EXPECT_FLOAT_EQ(out[i], expected[i]) << i;
  conv.run(in.data(), 1, 3, 3, out.data(), true);
  for (std::size_t i = 0; i < 16; ++i) EXPECT_FLOAT_EQ(out[i], std::max(0.0f, expected[i])) << i;
}

// The definition, summed in double, against the vector loops: several channels, a kernel of
// unequal sides dilated both ways, with unequal padding (the padded copy) and without (read
// in place), output rows of 1 to 70 pixels (blocks of 1, 2, 3 and 4 vectors, rows narrower
// than a vector, the last vector overlapping the one before), two images, with and without
// ReLU; and nothing is written past the output.
TEST(DirectConv2d, MatchesTheDefinitionOnAnyShape) {
  cv::RNG rng(7);
  const std::vector<int> out_widths{1, 7, 8, 9, 20, 33, 46, 70};
  int checked = 0;
  for (bool padding : {true, false}) {
    kestrel::vision::Conv2dShape s;
    s.in_channels = 3;
    s.out_channels = 5;
    s.kernel_h = 3;
    s.kernel_w = 5;
    s.dilation_h = 2;
    s.dilation_w = 2;
    if (padding) {
      s.pad_top = 2;
      s.pad_left = 1;
      s.pad_right = 3;
    }
    std::vector<float> w(std::size_t(5 * 3 * 3 * 5)), b(5);
    for (auto& v : w) v = float(rng.uniform(-1.0, 1.0));
    for (auto& v : b) v = float(rng.uniform(-1.0, 1.0));
    kestrel::vision::DirectConv2d conv(s, w, b);
    for (int ow_wanted : out_widths) {
      // The kernel spans 9 columns and 5 rows; the padding adds 4 columns and 2 rows.
      const int width = ow_wanted + (padding ? 4 : 8), h = padding ? 6 : 8;
      for (bool relu : {false, true}) {
        const int batch = 2, oh = conv.out_height(h), ow = conv.out_width(width);
        ASSERT_EQ(oh, 4);
        ASSERT_EQ(ow, ow_wanted);
        std::vector<float> in(std::size_t(batch * 3 * h * width));
        for (auto& v : in) v = float(rng.uniform(-2.0, 2.0));
        const std::size_t n_out = std::size_t(batch * 5 * oh * ow);
        std::vector<float> out(n_out + 16, -12345.0f);
        conv.run(in.data(), batch, h, width, out.data(), relu);
        for (int n = 0; n < batch; ++n) {
          for (int o = 0; o < 5; ++o) {
            for (int y = 0; y < oh; ++y) {
              for (int x = 0; x < ow; ++x) {
                double sum = b[std::size_t(o)];
                for (int c = 0; c < 3; ++c) {
                  for (int ky = 0; ky < 3; ++ky) {
                    for (int kx = 0; kx < 5; ++kx) {
                      const int iy = y + 2 * ky - s.pad_top, ix = x + 2 * kx - s.pad_left;
                      if (iy < 0 || iy >= h || ix < 0 || ix >= width) continue;
                      sum += double(w[std::size_t(((o * 3 + c) * 3 + ky) * 5 + kx)]) *
                             double(in[std::size_t(((n * 3 + c) * h + iy) * width + ix)]);
                    }
                  }
                }
                if (relu) sum = std::max(sum, 0.0);
                const float got = out[std::size_t(((n * 5 + o) * oh + y) * ow + x)];
                ASSERT_NEAR(got, sum, 1e-5 * (1 + std::abs(sum)))
                    << "padding " << padding << " width " << ow << " relu " << relu << " at "
                    << n << "," << o << "," << y << "," << x;
                ++checked;
              }
            }
          }
        }
        for (std::size_t i = n_out; i < out.size(); ++i) ASSERT_EQ(out[i], -12345.0f) << ow;
      }
    }
  }
  EXPECT_EQ(checked, 2 * 2 * 2 * 5 * 4 * std::accumulate(out_widths.begin(), out_widths.end(), 0));
}

TEST(DirectConv2d, WeightsOrBiasesOfTheWrongCountAreRefused) {
  kestrel::vision::Conv2dShape s;
  s.out_channels = 2;
  s.kernel_h = s.kernel_w = 3;
  try {
    kestrel::vision::DirectConv2d(s, std::vector<float>(17), {});
    ADD_FAILURE() << "17 weights for 18 taps were taken";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("17 weights for 18 taps"));
  }
  try {
    kestrel::vision::DirectConv2d(s, std::vector<float>(18), std::vector<float>(3));
    ADD_FAILURE() << "3 biases for 2 kernels were taken";
  } catch (const std::invalid_argument& e) {
    EXPECT_THAT(e.what(), HasSubstr("3 biases for 2 kernels"));
  }
}

// convolution auto (the default) runs the circle nets' 7x7 layer directly, dnn through
// cv::dnn's own layer: the same probabilities to 1e-5 patch by patch. Loading a model
// elsewhere afterwards gets cv::dnn's own layer (the direct one is registered for the node's
// import only).
TEST(CnnCircle, DirectConvolutionAgreesWithCvDnnsOwnAndStaysInTheNode) {
  std::vector<cv::Mat> images;
  for (int i = 0; i < 12; ++i) {
    cv::Mat m(28, 28, CV_8UC1, cv::Scalar(90 + 10 * i));
    cv::circle(m, {14, 14}, 3 + i % 8, cv::Scalar(i % 2 ? 20 : 240), 2);
    images.push_back(m);
  }
  for (int k : {10, 3}) {
    std::map<std::string, std::vector<std::vector<float>>> scores;
    for (const char* engine : {"auto", "dnn"}) {
      Harness h("cnn", {{"model", circle_model(k).string()},
                        {"target_class", "target"},
                        {"convolution", engine}});
      h.unwire("mask");
      h.input("patches", proposals(images, {640, 480}));
      h.process();
      for (const auto& c : h.outputs<kestrel::vision::Classes>("classes").at(0)->items)
        scores[engine].push_back(c.scores);
      h.stop();
      EXPECT_EQ(h.metrics()["direct_conv_layers"], std::string(engine) == "auto" ? 1 : 0)
          << engine << " k" << k;
    }
    ASSERT_EQ(scores["auto"].size(), images.size());
    ASSERT_EQ(scores["dnn"].size(), images.size());
    for (std::size_t i = 0; i < images.size(); ++i) {
      for (std::size_t j = 0; j < 2; ++j)
        EXPECT_NEAR(scores["auto"][i][j], scores["dnn"][i][j], 1e-5) << "k" << k << " " << i;
    }
  }
  cv::dnn::Net net = cv::dnn::readNetFromONNX(circle_model(3).string());
  cv::Ptr<cv::dnn::Layer> conv = onnx_layer(net, "conv");
  ASSERT_TRUE(conv);
  EXPECT_EQ(conv->type, "Convolution");
}

// Frame mode on the GAP model, whose three layers (5x5 on one channel, 3x3 on three) are all
// direct: the heat map agrees with cv::dnn's own to 1e-5.
TEST(Cnn, FrameModeDirectConvolutionAgreesWithCvDnnsOwn) {
  cv::Mat frame(120, 160, CV_8UC1, cv::Scalar(128));
  cv::line(frame, {10, 60}, {150, 70}, cv::Scalar(60), 2);
  cv::circle(frame, {40, 30}, 12, cv::Scalar(200), 3);
  std::map<std::string, cv::Mat> heat;
  for (const char* engine : {"auto", "dnn"}) {
    Harness h("cnn", {{"model", gap_model()}, {"mode", "frame"}, {"convolution", engine}});
    h.input("image", gray(frame));
    h.process();
    heat[engine] = h.outputs<kestrel::Detections>("detections").at(0)->heat_map.clone();
    h.stop();
    EXPECT_EQ(h.metrics()["direct_conv_layers"], std::string(engine) == "auto" ? 3 : 0)
        << engine;
  }
  ASSERT_EQ(heat["auto"].size(), cv::Size(160, 120));
  EXPECT_LE(cv::norm(heat["auto"], heat["dnn"], cv::NORM_INF), 1e-5);
  double lo = 0, hi = 0;
  cv::minMaxLoc(heat["dnn"], &lo, &hi);
  EXPECT_GT(hi - lo, 0.01);  // a map with something in it
}

}  // namespace
