// The cap mission's preprocessors, classifier, controller and sinks on the single-node harness.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/glvq_model.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;
namespace fs = std::filesystem;
namespace kv = kestrel::vision;

namespace {

kestrel::Image mono(int w, int h) { return {cv::Mat::zeros(h, w, CV_8UC1), "mono8"}; }

TEST(GridCheck, EmitsTheLayoutAndExitsEarlyOnAConfidentCentreTarget) {
  Harness h("grid_check", {{"early_exit", 0.5}});
  h.input("image", mono(176, 144));
  h.process();
  auto rois = h.outputs<kestrel::Rois>("rois");
  ASSERT_EQ(rois[0]->boxes.size(), 19u);
  EXPECT_EQ(rois[0]->boxes[0], cv::Rect(53, 37, 70, 70));
  EXPECT_EQ(rois[0]->frame_size, cv::Size(176, 144));
  // Last frame's target was confident and at the centre: only level 0 now.
  kestrel::Detections centre;
  centre.items.push_back({0, "cap", 0.8f, cv::Rect2f(80, 64, 16, 16)});
  h.input("image", mono(176, 144));
  h.input("detections", centre);
  h.process();
  EXPECT_EQ(h.outputs<kestrel::Rois>("rois")[1]->boxes.size(), 1u);
  // Confident in ring 1: levels 0 and 1; not confident: everything.
  kestrel::Detections ring1;
  ring1.items.push_back({0, "cap", 0.8f, cv::Rect2f(107, 64, 16, 16)});
  h.input("image", mono(176, 144));
  h.input("detections", ring1);
  h.process();
  EXPECT_EQ(h.outputs<kestrel::Rois>("rois")[2]->boxes.size(), 7u);
  centre.items[0].score = 0.3f;
  h.input("image", mono(176, 144));
  h.input("detections", centre);
  h.process();
  EXPECT_EQ(h.outputs<kestrel::Rois>("rois")[3]->boxes.size(), 19u);

  Harness small("grid_check");
  small.input("image", mono(50, 50));
  EXPECT_THROW(small.process(), kestrel::Error);
}

TEST(Crop, ViewsIntoTheFrameOrTheWholeImage) {
  Harness h("crop");
  kestrel::Image frame = mono(176, 144);
  frame.mat.at<std::uint8_t>(40, 60) = 255;
  kestrel::Rois rois{{cv::Rect(53, 37, 70, 70), cv::Rect(150, 100, 70, 70)}, {176, 144}};
  h.input("image", frame);
  h.input("rois", rois);
  h.process();
  auto p = h.outputs<kv::Patches>("patches")[0];
  ASSERT_EQ(p->images.size(), 2u);
  EXPECT_EQ(p->images[0].at<std::uint8_t>(3, 7), 255);
  EXPECT_EQ(p->images[0].data, frame.mat.ptr(37, 53));  // shared, not copied
  EXPECT_EQ(p->rois[1], cv::Rect(150, 100, 26, 44));    // clipped

  Harness whole("crop");
  whole.input("image", frame);
  whole.process();
  EXPECT_EQ(whole.outputs<kv::Patches>("patches")[0]->rois.at(0), cv::Rect(0, 0, 176, 144));

  Harness outside("crop");
  outside.input("image", frame);
  outside.input("rois", kestrel::Rois{{cv::Rect(500, 500, 10, 10)}, {176, 144}});
  EXPECT_THROW(outside.process(), kestrel::Error);
}

TEST(CcdNode, FeaturesAndShapeBoxesInFramePixels) {
  Harness h("ccd", {{"normalize", "none"}});
  cv::Mat frame = cv::Mat::zeros(144, 176, CV_8UC1);
  cv::circle(frame, {88, 72}, 10, cv::Scalar(255), cv::FILLED);
  kv::Patches p;
  p.images = {frame(cv::Rect(53, 37, 70, 70)), frame(cv::Rect(0, 0, 70, 70))};
  p.rois = {cv::Rect(53, 37, 70, 70), cv::Rect(0, 0, 70, 70)};
  p.frame_size = frame.size();
  h.input("patches", p);
  h.process();
  auto f = h.outputs<kv::FeatureSet>("features")[0];
  ASSERT_EQ(f->items.size(), 2u);
  EXPECT_EQ(f->items[0].values.size(), 360);
  EXPECT_NEAR(f->items[0].values.mean(), 10.0f, 1.0f);  // (35, 35) is the circle's centre
  EXPECT_EQ(f->shapes[0], cv::Rect2f(78, 62, 21, 21));
  EXPECT_EQ(f->items[1].values.sum(), 0.0f);  // empty window
  EXPECT_TRUE(f->shapes[1].empty());

  EXPECT_THROW(Harness("ccd", {{"fixed_point", {1, 2, 3}}}), kestrel::Error);
  Harness color("ccd");
  kv::Patches bgr{{cv::Mat(70, 70, CV_8UC3)}, {cv::Rect(0, 0, 70, 70)}, {70, 70}, "bgr8"};
  color.input("patches", bgr);
  EXPECT_THROW(color.process(), kestrel::Error);
}

TEST(Flatten, PixelsRowByRowScaled) {
  Harness h("flatten", {{"width", 2}, {"height", 2}, {"scale", 1.0}});
  cv::Mat m = (cv::Mat_<std::uint8_t>(4, 4) << 0, 0, 8, 8, 0, 0, 8, 8, 4, 4, 2, 2, 4, 4, 2, 2);
  h.input("image", kestrel::Image{m, "mono8"});
  h.process();
  auto f = h.outputs<kv::FeatureSet>("features")[0];
  ASSERT_EQ(f->items.at(0).values.size(), 4);
  EXPECT_EQ(f->items[0].values, Eigen::Vector4f(0, 8, 4, 2));
  EXPECT_THROW(Harness("flatten", {{"width", 2}}), kestrel::Error);
}

// A model that separates "cap" (first feature high) from "other", 4 features, 2 components.
fs::path tiny_model(const fs::path& dir) {
  Eigen::MatrixXf x(4, 40);
  std::vector<int> y;
  for (int i = 0; i < 40; ++i) {
    int c = i % 2;
    x.col(i) << (c ? -1.0f : 1.0f) * (1 + 0.01f * i), 0.02f * (i % 5), 0.01f * (i % 3), 0;
    y.push_back(c);
  }
  kv::GlvqTraining s;
  s.components = 2;
  s.prototypes_per_class = 1;
  s.epochs = 5;
  auto m = kv::train_glvq(x, y, {"cap", "other"}, s);
  m.save(dir / "tiny.json");
  return dir / "tiny.json";
}

kv::FeatureSet features(std::vector<std::vector<float>> rows) {
  kv::FeatureSet f;
  f.frame_size = {176, 144};
  for (std::size_t i = 0; i < rows.size(); ++i) {
    kestrel::Features item;
    item.values = Eigen::Map<Eigen::VectorXf>(rows[i].data(), long(rows[i].size()));
    item.roi = cv::Rect(int(i) * 10, 0, 70, 70);
    f.items.push_back(item);
    f.shapes.push_back(i == 0 ? cv::Rect2f(5, 5, 20, 20) : cv::Rect2f());
  }
  return f;
}

TEST(PcaAndGlvq, ProjectClassifyAndReportTheBestCapFirst) {
  fs::path d = kestrel::test::scratch_dir("glvq");
  fs::path model = tiny_model(d);
  Harness pca("pca", {{"model", model.string()}});
  pca.input("features", features({{1.2f, 0, 0, 0}, {-1.1f, 0, 0, 0}, {1.0f, 0.05f, 0, 0}}));
  pca.process();
  auto z = pca.outputs<kv::FeatureSet>("features")[0];
  ASSERT_EQ(z->items[0].values.size(), 2);
  EXPECT_EQ(z->items[2].roi, cv::Rect(20, 0, 70, 70));

  Harness glvq("glvq", {{"model", model.string()}});
  glvq.input("features", *z);
  glvq.process();
  auto classes = glvq.outputs<kv::Classes>("classes")[0];
  ASSERT_EQ(classes->items.size(), 3u);
  EXPECT_EQ(classes->items[0].name, "cap");
  EXPECT_EQ(classes->items[1].name, "other");
  EXPECT_EQ(classes->items[2].name, "cap");
  for (const auto& c : classes->items) {
    EXPECT_LT(c.mu, 0);
    EXPECT_GE(c.distance, 0);
  }
  auto dets = glvq.outputs<kestrel::Detections>("detections")[0];
  ASSERT_EQ(dets->items.size(), 2u);
  EXPECT_GE(dets->items[0].score, dets->items[1].score);
  for (const auto& det : dets->items) {
    // The shape's box where the extractor gave one, else the window.
    EXPECT_TRUE(det.box == cv::Rect2f(5, 5, 20, 20) || det.box == cv::Rect2f(20, 0, 70, 70));
  }

  EXPECT_THROW(Harness("pca", {{"model", model.string()}, {"components", 3}}).process(),
               kestrel::Error);
  Harness wrong("pca", {{"model", model.string()}});
  wrong.input("features", features({{1, 2, 3}}));
  try {
    wrong.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("item 0 has 3 features"));
  }
  Harness target("glvq", {{"model", model.string()}, {"target_class", "hat"}});
  EXPECT_THROW(target.process(), kestrel::Error);
  fs::remove_all(d);
}

TEST(GlvqTrain, WritesAModelTheClassifierLoads) {
  fs::path d = kestrel::test::scratch_dir("train");
  Harness h("glvq_train", {{"pca_components", 2},
                           {"prototypes_per_class", 1},
                           {"epochs", 5},
                           {"out", (d / "m.json").string()}});
  for (int i = 0; i < 20; ++i) {
    float s = i % 2 ? -1.0f : 1.0f;
    h.input("features", features({{s, 0.1f * (i % 3), 0, 0.05f * i}}));
    h.input("label", kv::Label{i % 2, i % 2 ? "other" : "cap"});
    h.process();
  }
  EXPECT_EQ(h.metrics()["samples"], 20);
  h.stop();
  auto m = kv::GlvqModel::load(d / "m.json");
  EXPECT_EQ(m.classes, (std::vector<std::string>{"cap", "other"}));
  EXPECT_EQ(m.components(), 2);
  EXPECT_EQ(m.training["train_accuracy"], 1.0);
  fs::remove_all(d);
}

TEST(ClassifierEval, AccuracyAndConfusion) {
  Harness h("classifier_eval");
  auto verdict = [](const std::string& name) {
    kv::Classes c;
    c.items.push_back({name == "cap" ? 0 : 1, name, 1.0f, -0.5f, {}, {}});
    return c;
  };
  const char* pairs[][2] = {
      {"cap", "cap"}, {"cap", "other"}, {"other", "other"}, {"other", "other"}};
  for (auto& [truth, predicted] : pairs) {
    h.input("classes", verdict(predicted));
    h.input("label", kv::Label{0, truth});
    h.process();
  }
  auto m = h.metrics();
  EXPECT_EQ(m["accuracy"], 0.75);
  EXPECT_EQ(m["samples"], 4);
  EXPECT_EQ(m["confusion"]["cap"]["other"], 1);
  EXPECT_EQ(m["confusion"]["other"]["other"], 2);
}

kestrel::Detections one(cv::Rect2f box, cv::Size frame = {176, 144}) {
  kestrel::Detections d;
  d.frame_size = frame;
  d.items.push_back({0, "cap", 0.9f, box});
  return d;
}

TEST(VelocityP, PapersPixelToVelocityThenProportionalSmoothing) {
  // Target 20 px right of and 10 px above the centre (88, 72): eq. (8) x_vel = 72 - 62 = 10,
  // eq. (9) y_vel = -(108 - 88) = -20, i.e. forward 10 px and right 20 px.
  Harness h("velocity_p", {{"gain", 1.0}, {"kp", 1.0}, {"deadband_px", 0}, {"max_speed_mps", 5}});
  h.input("detections", one({103, 57, 10, 10}));
  h.process();
  double m_per_px = 2 * std::tan(32 * CV_PI / 180) / 176;
  auto v = h.outputs<kestrel::VelocitySetpoint>("velocity")[0];
  EXPECT_NEAR(v->vx, 10 * m_per_px, 1e-9);
  EXPECT_NEAR(v->vy, 20 * m_per_px, 1e-9);

  // kp 0.5 from rest: half way each frame; lost for lost_frames: hover.
  Harness s(
      "velocity_p",
      {{"gain", 1.0}, {"kp", 0.5}, {"deadband_px", 0}, {"lost_frames", 2}, {"max_speed_mps", 5}});
  for (int i = 0; i < 2; ++i) {
    s.input("detections", one({103, 57, 10, 10}));
    s.process();
  }
  for (int i = 0; i < 2; ++i) {
    s.input("detections", kestrel::Detections{{}, {176, 144}, {}});
    s.process();
  }
  auto out = s.outputs<kestrel::VelocitySetpoint>("velocity");
  ASSERT_EQ(out.size(), 4u);
  EXPECT_NEAR(out[0]->vx, 0.5 * 10 * m_per_px, 1e-9);
  EXPECT_NEAR(out[1]->vx, 0.75 * 10 * m_per_px, 1e-9);
  EXPECT_NEAR(out[2]->vx, 0.875 * 10 * m_per_px, 1e-9);  // lost once: v_d held
  EXPECT_EQ(out[3]->vx, 0.0);                            // lost twice: hover
  EXPECT_EQ(out[3]->vy, 0.0);

  // Speed limit and deadband.
  Harness lim("velocity_p", {{"gain", 100.0}, {"kp", 1.0}, {"max_speed_mps", 0.3}});
  lim.input("detections", one({0, 0, 10, 10}));
  lim.process();
  auto l = lim.outputs<kestrel::VelocitySetpoint>("velocity")[0];
  EXPECT_NEAR(std::hypot(l->vx, l->vy), 0.3, 1e-9);
  Harness dead("velocity_p", {{"kp", 1.0}, {"deadband_px", 5}});
  dead.input("detections", one({84, 68, 10, 10}));  // 1 px off
  dead.process();
  EXPECT_EQ(dead.outputs<kestrel::VelocitySetpoint>("velocity")[0]->vx, 0.0);
}

TEST(TrackScore, InViewErrorsPrecisionAndRecall) {
  Harness h("track_score", {{"settle_frames", 1}, {"match_px", 5}});
  // Frame 0 (settling): centred, detected. Frame 1: 30 px right, detected 2 px off.
  // Frame 2: 40 px down, detection far off. Frame 3: out of view, nothing detected.
  struct F {
    cv::Rect2f truth;
    bool detect;
    cv::Rect2f det;
  } frames[] = {{{83, 67, 10, 10}, true, {83, 67, 10, 10}},
                {{113, 67, 10, 10}, true, {115, 67, 10, 10}},
                {{83, 107, 10, 10}, true, {10, 10, 10, 10}},
                {{300, 67, 10, 10}, false, {}}};
  for (const auto& f : frames) {
    h.input("truth", one(f.truth));
    h.input("detections", f.detect ? one(f.det) : kestrel::Detections{{}, {176, 144}, {}});
    h.process();
  }
  auto m = h.metrics();
  EXPECT_EQ(m["frames"], 4);
  EXPECT_EQ(m["in_view_fraction"], 0.75);
  EXPECT_NEAR(m["center_error_mean_px"].get<double>(), (30 + 40 + 217) / 3.0, 1e-9);
  EXPECT_NEAR(m["center_error_p95_px"].get<double>(), 217.25, 1e-9);  // its 0.25 px bin
  EXPECT_NEAR(m["precision"].get<double>(), 2.0 / 3.0, 1e-9);
  EXPECT_NEAR(m["recall"].get<double>(), 2.0 / 3.0, 1e-9);
  EXPECT_NEAR(m["target_error_mean_px"].get<double>(), 1.0, 1e-9);
}

TEST(ImageWriter, ClassFoldersAsImageFolderReadsThem) {
  fs::path d = kestrel::test::scratch_dir("writer");
  std::ofstream(d / "stale.png") << "old";
  Harness h("image_writer", {{"dir", d.string()}, {"mode", "classes"}, {"clear", true}});
  for (int i = 0; i < 3; ++i) {
    h.set_header({std::uint64_t(i), 0});
    h.input("image", kestrel::Image{cv::Mat(4, 4, CV_8UC3, cv::Scalar(i, i, i)), "bgr8"});
    h.input("label", kv::Label{i % 2, i % 2 ? "other" : "cap"});
    h.process();
  }
  EXPECT_FALSE(fs::exists(d / "stale.png"));
  EXPECT_TRUE(fs::exists(d / "cap" / "000000.png"));
  EXPECT_TRUE(fs::exists(d / "other" / "000001.png"));
  EXPECT_TRUE(fs::exists(d / "cap" / "000002.png"));
  EXPECT_EQ(cv::imread((d / "cap" / "000002.png").string()).at<cv::Vec3b>(0, 0)[0], 2);

  Harness overlay("image_writer", {{"dir", (d / "o").string()}, {"overlay", true}});
  overlay.input("image", mono(176, 144));
  overlay.input("detections", one({80, 60, 16, 16}));
  overlay.input("velocity", kestrel::VelocitySetpoint{0.5, 0, 0, 0});
  overlay.process();
  cv::Mat drawn = cv::imread((d / "o" / "000000.png").string());
  EXPECT_EQ(drawn.channels(), 3);
  EXPECT_EQ(drawn.at<cv::Vec3b>(60, 80), cv::Vec3b(0, 0, 255));  // the target's red box

  Harness unlabeled("image_writer", {{"dir", d.string()}, {"mode", "classes"}});
  unlabeled.input("image", mono(4, 4));
  EXPECT_THROW(unlabeled.process(), kestrel::Error);
  fs::remove_all(d);
}

TEST(Jsonl, OneLinePerPacketOfAnyType) {
  fs::path d = kestrel::test::scratch_dir("jsonl");
  {
    Harness h("jsonl", {{"file", (d / "log.jsonl").string()}});
    h.set_header({7, 123});
    h.input("in", kestrel::VelocitySetpoint{0.25, -0.5, 0, 0});
    h.process();
    h.set_header({8, 124});
    h.input("in", kv::Label{1, "other"});
    h.process();
    h.set_header({9, 125});
    h.input("in", mono(6, 4));
    h.process();
    h.stop();
  }
  std::ifstream in(d / "log.jsonl");
  std::vector<nlohmann::json> lines;
  for (std::string l; std::getline(in, l);) lines.push_back(nlohmann::json::parse(l));
  ASSERT_EQ(lines.size(), 3u);
  EXPECT_EQ(lines[0]["seq"], 7);
  EXPECT_EQ(lines[0]["capture_ns"], 123);
  EXPECT_EQ(lines[0]["type"], "velocity");
  EXPECT_EQ(lines[0]["value"]["vy"], -0.5);
  EXPECT_EQ(lines[1]["value"]["name"], "other");
  EXPECT_EQ(lines[2]["value"]["width"], 6);
  EXPECT_EQ(lines[2]["value"]["encoding"], "mono8");
  fs::remove_all(d);
}

}  // namespace
