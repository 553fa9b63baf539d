// The cap mission's preprocessors, classifier, controller and sinks on the single-node harness.
#include <gtest/gtest.h>
#include <sys/resource.h>

#include <csignal>
#include <filesystem>
#include <fstream>
#include <iterator>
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

std::string bytes(const fs::path& f) {
  std::ifstream in(f, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// Files of this process may grow to `bytes` only, a full disk without mounting one: a write
// past it fails with EFBIG (SIGXFSZ ignored), as a write to a full file system does with
// ENOSPC. Restored on scope exit.
class FileSizeLimit {
 public:
  explicit FileSizeLimit(rlim_t bytes) {
    getrlimit(RLIMIT_FSIZE, &old_);
    old_handler_ = std::signal(SIGXFSZ, SIG_IGN);
    rlimit r = old_;
    r.rlim_cur = bytes;
    setrlimit(RLIMIT_FSIZE, &r);
  }
  ~FileSizeLimit() {
    setrlimit(RLIMIT_FSIZE, &old_);
    std::signal(SIGXFSZ, old_handler_);
  }

 private:
  rlimit old_{};
  void (*old_handler_)(int) = nullptr;
};

// The hidden part files a writer leaves beside its targets (none, after any run).
std::vector<std::string> part_files(const fs::path& dir) {
  std::vector<std::string> out;
  for (const auto& e : fs::recursive_directory_iterator(dir)) {
    if (e.path().filename().string().find(".part") != std::string::npos)
      out.push_back(e.path().string());
  }
  return out;
}

// A frame of noise: no codec makes it small.
kestrel::Image noise(int w, int h, int seed) {
  cv::Mat m(h, w, CV_8UC3);
  cv::RNG(seed).fill(m, cv::RNG::UNIFORM, 0, 256);
  return {m, "bgr8"};
}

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
  kv::Patches bgr{{cv::Mat(70, 70, CV_8UC3)}, {cv::Rect(0, 0, 70, 70)}, {70, 70}, "bgr8", {}};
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

TEST(Glvq, AModelWithoutTheTargetClassStartsWhenDetectionsIsUnwired) {
  // Ten classes, none of them the default target_class "cap".
  fs::path d = kestrel::test::scratch_dir("glvq10");
  Eigen::MatrixXf x(4, 100);
  std::vector<int> y;
  std::vector<std::string> names;
  for (int c = 0; c < 10; ++c) names.push_back("digit" + std::to_string(c));
  for (int i = 0; i < 100; ++i) {
    x.col(i) << float(i % 10), 0.01f * float(i % 7), float((i % 10) % 3), 0.5f;
    y.push_back(i % 10);
  }
  kv::GlvqTraining settings;
  settings.components = 2;
  settings.prototypes_per_class = 1;
  settings.epochs = 3;
  kv::train_glvq(x, y, names, settings).save(d / "ten.json");

  Harness h("glvq", {{"model", (d / "ten.json").string()}});
  h.unwire("detections");
  h.input("features", features({{0.5f, 0.25f}}));
  h.process();  // starts: no target class needed
  auto classes = h.outputs<kv::Classes>("classes");
  ASSERT_EQ(classes.size(), 1u);
  ASSERT_EQ(classes[0]->items.size(), 1u);
  EXPECT_EQ(classes[0]->items[0].name.rfind("digit", 0), 0u);
  EXPECT_TRUE(h.outputs<kestrel::Detections>("detections").empty());

  // Wired, the target class must exist: the error names it and the model.
  Harness wired("glvq", {{"model", (d / "ten.json").string()}});
  wired.input("features", features({{0.5f, 0.25f}}));
  try {
    wired.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("target_class 'cap' is not a class of model '"));
  }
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

TEST(GlvqTrain, AFailedRunOrAFailedWriteLeavesTheOldModel) {
  fs::path d = kestrel::test::scratch_dir("train_fail");
  fs::path out = d / "m.json";
  std::ofstream(out) << "OLD";
  auto feed = [](Harness& h) {
    for (int i = 0; i < 20; ++i) {
      h.input("features", features({{i % 2 ? -1.0f : 1.0f, 0.1f * (i % 3), 0, 0.05f * i}}));
      h.input("label", kv::Label{i % 2, i % 2 ? "other" : "cap"});
      h.process();
    }
  };
  nlohmann::json params = {
      {"pca_components", 2}, {"prototypes_per_class", 1}, {"epochs", 5}, {"out", out.string()}};
  Harness failed_run("glvq_train", params);
  feed(failed_run);
  failed_run.stop(/*run_failed=*/true);  // another node failed: no model from partial data
  EXPECT_EQ(bytes(out), "OLD");

  Harness full_disk("glvq_train", params);
  feed(full_disk);
  try {
    FileSizeLimit limit(100);
    full_disk.stop();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("cannot write '" + out.string() + "': File too large"));
  }
  EXPECT_EQ(bytes(out), "OLD");
  EXPECT_THAT(part_files(d), testing::IsEmpty());
  fs::remove_all(d);
}

TEST(ClassifierEval, AccuracyAndConfusion) {
  Harness h("classifier_eval");
  auto verdict = [](const std::string& name) {
    kv::Classes c;
    c.items.push_back({name == "cap" ? 0 : 1, name, 1.0f, -0.5f, {}, {}, {}});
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
  EXPECT_TRUE(fs::exists(d / "stale.png"));  // not this node's: clear leaves it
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

TEST(ImageWriter, ClearDeletesOnlyTheFilesItWrote) {
  fs::path d = kestrel::test::scratch_dir("writer_clear");
  fs::create_directories(d / "sub");
  fs::create_directories(d / "cap");
  cv::Mat px(4, 4, CV_8UC3, cv::Scalar(5, 5, 5));
  // A user's images: one beside the output, one in a subfolder, one in a class folder with
  // the writer's own naming.
  cv::imwrite((d / "foreign.png").string(), px);
  cv::imwrite((d / "sub" / "keep.png").string(), px);
  cv::imwrite((d / "cap" / "000007.png").string(), px);
  auto write = [&](bool clear, int n) {
    Harness h("image_writer", {{"dir", d.string()}, {"mode", "classes"}, {"clear", clear}});
    for (int i = 0; i < n; ++i) {
      h.set_header({std::uint64_t(i), 0});
      h.input("image", kestrel::Image{px, "bgr8"});
      h.input("label", kv::Label{i % 2, i % 2 ? "other" : "cap"});
      h.process();
    }
    h.stop();
    return h.metrics();
  };
  write(false, 4);  // cap/000000, other/000001, cap/000002, other/000003
  ASSERT_TRUE(fs::exists(d / "other" / "000003.png"));
  auto m = write(true, 1);  // a rerun with fewer samples: the earlier files go first
  EXPECT_EQ(m["cleared"], 4);
  EXPECT_TRUE(fs::exists(d / "cap" / "000000.png"));  // written again by the rerun
  EXPECT_FALSE(fs::exists(d / "other" / "000001.png"));
  EXPECT_FALSE(fs::exists(d / "cap" / "000002.png"));
  EXPECT_FALSE(fs::exists(d / "other" / "000003.png"));
  EXPECT_TRUE(fs::exists(d / "foreign.png"));
  EXPECT_TRUE(fs::exists(d / "sub" / "keep.png"));
  EXPECT_TRUE(fs::exists(d / "cap" / "000007.png"));
  EXPECT_EQ(bytes(d / ".kestrel-image_writer.list"), "cap/000000.png\n");
  fs::remove_all(d);
}

TEST(ImageWriter, AFailedWriteFailsNamingTheFileAndTheError) {
  fs::path d = kestrel::test::scratch_dir("writer_full");
  Harness h("image_writer", {{"dir", d.string()}});
  h.input("image", noise(64, 64, 1));  // a PNG of noise: more than 4 KB
  try {
    FileSizeLimit limit(4096);
    h.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(),
                HasSubstr("cannot write '" + (d / "000000.png").string() + "': File too large"));
  }
  EXPECT_FALSE(fs::exists(d / "000000.png"));
  EXPECT_THAT(part_files(d), testing::IsEmpty());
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

TEST(Jsonl, AFullDiskOrAFailedRunLeavesTheOldFile) {
  // A device that is always full: flushed, the line's write fails at once.
  Harness flushed("jsonl", {{"file", "/dev/full"}, {"flush", true}});
  flushed.input("in", kv::Label{1, "other"});
  try {
    flushed.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("cannot write '/dev/full': No space left on device"));
  }
  Harness buffered("jsonl", {{"file", "/dev/full"}});
  buffered.input("in", kv::Label{1, "other"});
  buffered.process();
  EXPECT_THROW(buffered.stop(), kestrel::Error);  // where the buffer is written

  fs::path d = kestrel::test::scratch_dir("jsonl_fail");
  fs::path file = d / "log.jsonl";
  std::ofstream(file) << "OLD\n";
  Harness full("jsonl", {{"file", file.string()}});
  try {
    FileSizeLimit limit(1000);
    for (int i = 0; i < 100; ++i) {
      full.input("in", kv::Label{i, "a label long enough to fill a thousand bytes soon"});
      full.process();
    }
    full.stop();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("cannot write '" + file.string() + "': File too large"));
  }
  EXPECT_EQ(bytes(file), "OLD\n");

  Harness failed_run("jsonl", {{"file", file.string()}});
  failed_run.input("in", kv::Label{1, "other"});
  failed_run.process();
  failed_run.stop(/*run_failed=*/true);
  EXPECT_EQ(bytes(file), "OLD\n");
  EXPECT_THAT(part_files(d), testing::IsEmpty());
  fs::remove_all(d);
}

// Frames a video file holds, decoded by the video source.
std::size_t frames_in(const fs::path& file) {
  Harness r("video", {{"file", file.string()}});
  while (!r.ended()) r.process();
  return r.outputs<kestrel::Image>("image").size();
}

TEST(VideoWriter, AFullDiskFailsTheRunAndLeavesTheOldVideo) {
  fs::path d = kestrel::test::scratch_dir("video_full");
  for (std::string name : {"rec.avi", "rec.mkv"}) {  // mjpg in AVI, ffv1 in Matroska
    SCOPED_TRACE(name);
    fs::path file = d / name;
    std::ofstream(file) << "OLD";
    Harness w("video_writer",
              {{"file", file.string()}, {"codec", name == "rec.avi" ? "mjpg" : "ffv1"}});
    try {
      FileSizeLimit limit(200000);  // a few of the 40 frames of noise
      for (int i = 0; i < 40; ++i) {
        w.input("image", noise(176, 144, i));
        w.process();
      }
      w.stop();
      FAIL() << "no throw";
    } catch (const kestrel::Error& e) {
      EXPECT_THAT(e.what(), HasSubstr("cannot write '" + file.string() + "': the file holds "));
      EXPECT_THAT(e.what(), HasSubstr(" of the 40 frames written (File too large: the file size "
                                      "limit is 200000 bytes)"));
    }
    EXPECT_EQ(bytes(file), "OLD");
    EXPECT_THAT(part_files(d), testing::IsEmpty());
  }
  fs::remove_all(d);
}

TEST(VideoWriter, AFailedRunLeavesTheOldVideo) {
  fs::path d = kestrel::test::scratch_dir("video_failed_run");
  std::ofstream(d / "rec.avi") << "OLD";
  Harness w("video_writer", {{"file", (d / "rec.avi").string()}});
  for (int i = 0; i < 5; ++i) {
    w.input("image", noise(64, 48, i));
    w.process();
  }
  w.stop(/*run_failed=*/true);
  EXPECT_EQ(bytes(d / "rec.avi"), "OLD");
  EXPECT_THAT(part_files(d), testing::IsEmpty());
  fs::remove_all(d);
}

TEST(VideoWriter, Ffv1IsLosslessH264AndMjpgQualityWork) {
  fs::path d = kestrel::test::scratch_dir("video_codecs");
  // A two-level mask: FFV1 gives back every pixel.
  std::vector<cv::Mat> masks;
  {
    Harness w("video_writer", {{"file", (d / "mask.mkv").string()}, {"codec", "ffv1"}});
    for (int i = 0; i < 10; ++i) {
      cv::Mat m(48, 64, CV_8UC1);
      cv::RNG(i).fill(m, cv::RNG::UNIFORM, 0, 2);
      masks.push_back(m * 255);
      w.input("image", kestrel::Image{masks.back(), "mono8"});
      w.process();
    }
    w.stop();
  }
  Harness r("video", {{"file", (d / "mask.mkv").string()}, {"encoding", "mono8"}});
  while (!r.ended()) r.process();
  auto back = r.outputs<kestrel::Image>("image");
  ASSERT_EQ(back.size(), 10u);
  for (int i = 0; i < 10; ++i) EXPECT_EQ(cv::norm(back[i]->mat, masks[i], cv::NORM_INF), 0) << i;

  auto write = [&](const std::string& name, nlohmann::json params) {
    params["file"] = (d / name).string();
    Harness w("video_writer", params);
    for (int i = 0; i < 10; ++i) {
      w.input("image", noise(64, 48, i));
      w.process();
    }
    w.stop();
    return fs::file_size(d / name);
  };
  write("small.mp4", {{"codec", "h264"}});
  EXPECT_EQ(frames_in(d / "small.mp4"), 10u);
  auto low = write("q10.avi", {{"quality", 10}}), high = write("q100.avi", {{"quality", 100}});
  EXPECT_EQ(frames_in(d / "q10.avi"), 10u);
  EXPECT_LT(low, high);
  // OpenCV's MJPEG encoder asserts on gray frames at quality >= 90 unless they go as colour.
  Harness gray("video_writer", {{"file", (d / "gray.avi").string()}, {"quality", 95}});
  gray.input("image", mono(64, 48));
  gray.process();
  gray.stop();
  EXPECT_EQ(frames_in(d / "gray.avi"), 1u);
  try {
    Harness bad("video_writer",
                {{"file", (d / "x.mkv").string()}, {"codec", "ffv1"}, {"quality", 50}});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("quality applies to codec mjpg in an .avi file"));
  }
  fs::remove_all(d);
}

// In a graph: the writers commit when the run ends well, and leave the old files when
// another node fails the run.
TEST(Writers, CommitAtTheEndOfAGoodRunOnlyAndNeverAfterAFailedOne) {
  fs::path d = kestrel::test::scratch_dir("writers_graph");
  auto graph = [&](bool fail) {
    std::string boom = fail ? R"(, {"id": "boom", "type": "test_throw",
        "params": {"every": 5}, "inputs": {"image": "src.image"}})"
                            : "";
    return R"({"nodes": [
      {"id": "src", "type": "test_counter", "params": {"count": 10, "width": 32, "height": 24}},
      {"id": "log", "type": "jsonl", "inputs": {"in": "src.image"},
       "params": {"file": ")" +
           (d / "log.jsonl").string() + R"("}},
      {"id": "rec", "type": "video_writer", "inputs": {"image": "src.image"},
       "params": {"file": ")" +
           (d / "rec.avi").string() + R"("}})" + boom + "]}";
  };
  for (std::string kind : {"sequential", "pipelined"}) {
    SCOPED_TRACE(kind);
    kestrel::RunOptions options;
    options.executor = kind;
    std::ofstream(d / "log.jsonl") << "OLD";
    std::ofstream(d / "rec.avi") << "OLD";
    auto r = kestrel::test::load(graph(true))->run(options);
    ASSERT_FALSE(r.ok);
    EXPECT_THAT(r.error, HasSubstr("test failure"));
    EXPECT_EQ(bytes(d / "log.jsonl"), "OLD");
    EXPECT_EQ(bytes(d / "rec.avi"), "OLD");
    EXPECT_THAT(part_files(d), testing::IsEmpty());

    r = kestrel::test::load(graph(false))->run(options);
    ASSERT_TRUE(r.ok) << r.error;
    std::ifstream in(d / "log.jsonl");
    int lines = 0;
    for (std::string l; std::getline(in, l);) ++lines;
    EXPECT_EQ(lines, 10);
    EXPECT_EQ(frames_in(d / "rec.avi"), 10u);
    EXPECT_THAT(part_files(d), testing::IsEmpty());
  }
  fs::remove_all(d);
}

}  // namespace
