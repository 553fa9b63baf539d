// The circular-target mission's nodes (thesis §2.4): the synthetic_targets source, Hough
// circle proposals, the affine-moment-invariant filter, crop_resize and detection_score.
#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <kestrel/pipeline.hpp>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/moments.hpp>
#include <kestrel/vision/target_scene.hpp>
#include <kestrel/vision/types.hpp>
#include <numbers>
#include <opencv2/imgproc.hpp>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;
namespace fs = std::filesystem;

namespace {

kestrel::Image mono(int w, int h, int value) {
  return {cv::Mat(h, w, CV_8UC1, cv::Scalar(value)), "mono8"};
}

cv::Vec3d scaled(const cv::Mat& mask) {
  return kestrel::vision::scaled_invariants(
      kestrel::vision::affine_invariants(cv::moments(mask, true)));
}

kestrel::Rois rois(std::vector<cv::Rect> boxes, cv::Size frame) { return {std::move(boxes), frame}; }

kestrel::Detections boxes(std::vector<cv::Rect2f> b, std::vector<float> scores = {}) {
  kestrel::Detections d;
  for (std::size_t i = 0; i < b.size(); ++i) {
    d.items.push_back({0, "x", scores.empty() ? 1.0f : scores[i], b[i]});
  }
  return d;
}

}  // namespace

TEST(AffineInvariants, AnEllipseAtAnyTiltMeasuresAsACircleASquareAsASquare) {
  cv::Mat m = cv::Mat::zeros(300, 300, CV_8U);
  cv::circle(m, {150, 150}, 100, 255, -1);
  cv::Vec3d circle = scaled(m);
  EXPECT_NEAR(circle[0], 1.0, 0.01);
  EXPECT_NEAR(circle[1], 0.0, 0.01);
  EXPECT_NEAR(circle[2], 0.0, 0.01);
  // A circle seen tilted by 60 degrees and turned: an ellipse of aspect 0.5.
  m.setTo(0);
  cv::ellipse(m, {150, 150}, {110, 55}, 35, 0, 360, 255, -1);
  cv::Vec3d ellipse = scaled(m);
  EXPECT_NEAR(cv::norm(ellipse - circle), 0.0, 0.02);
  // A square, turned: I1 = 1/144 against the ellipse's 1/(16 pi^2), 16 pi^2 / 144 = 1.0966.
  m.setTo(0);
  cv::RotatedRect square({150, 150}, {150, 150}, 20);
  cv::Point2f corners[4];
  square.points(corners);
  std::vector<cv::Point> poly(corners, corners + 4);
  cv::fillConvexPoly(m, poly, 255);
  EXPECT_NEAR(scaled(m)[0], 16 * std::numbers::pi * std::numbers::pi / 144, 0.01);
  // An equilateral triangle: I1 = 1/108, so 1.462.
  m.setTo(0);
  std::vector<cv::Point> tri = {{150, 40}, {245, 205}, {55, 205}};
  cv::fillConvexPoly(m, tri, 255);
  EXPECT_NEAR(scaled(m)[0], 16 * std::numbers::pi * std::numbers::pi / 108, 0.02);
  EXPECT_EQ(kestrel::vision::affine_invariants(cv::moments(cv::Mat::zeros(4, 4, CV_8U), true)),
            cv::Vec3d(0, 0, 0));
}

TEST(AffineInvariants, AnAsymmetricShapeKeepsAllThreeUnderShearAndScale) {
  // A lopsided quadrilateral: I2 and I3 are not 0. Sheared, squeezed, turned and shrunk it
  // keeps them (up to the pixels' rounding), and a mirror image changes the sign of neither
  // I2 nor I3 (they are even in the odd moments).
  const std::vector<cv::Point2d> shape = {{-60, -40}, {70, -20}, {20, 50}, {-40, 30}};
  auto draw = [](const std::vector<cv::Point2d>& pts, const cv::Matx22d& a) {
    cv::Mat m = cv::Mat::zeros(400, 400, CV_8U);
    std::vector<cv::Point> poly;
    for (const auto& p : pts) {
      const cv::Vec2d q = a * cv::Vec2d(p.x, p.y);
      poly.emplace_back(int(std::lround(200 + q[0])), int(std::lround(200 + q[1])));
    }
    cv::fillConvexPoly(m, poly, 255);
    return scaled(m);
  };
  const cv::Vec3d upright = draw(shape, cv::Matx22d::eye() * 2.0);
  EXPECT_GT(std::abs(upright[1]), 1e-3);
  EXPECT_GT(std::abs(upright[2]), 1e-3);
  const double t = 0.6;
  const cv::Matx22d turn(std::cos(t), -std::sin(t), std::sin(t), std::cos(t));
  const cv::Matx22d shear(1.0, 0.5, 0.0, 0.7);
  for (const cv::Matx22d& a : {turn * shear * 1.5, shear * 2.2, cv::Matx22d(-2, 0, 0, 2)}) {
    const cv::Vec3d v = draw(shape, a);
    for (int i = 0; i < 3; ++i) {
      EXPECT_NEAR(v[i], upright[i], 0.03 * std::max(1.0, std::abs(upright[i]))) << "I" << i + 1;
    }
  }
}

TEST(SyntheticTargets, AFrameIsItsSeedsAndIndexsAndItsTruthHoldsTheTargets) {
  Harness a("synthetic_targets", {{"seed", 7}, {"targets", {2, 3}}, {"decoys", {1, 2}}});
  Harness b("synthetic_targets", {{"seed", 7}, {"targets", {2, 3}}, {"decoys", {1, 2}}});
  for (int i = 0; i < 3; ++i) a.process();
  b.set_header({2, 0});
  b.process();
  const auto fa = a.outputs<kestrel::Image>("image");
  const auto fb = b.outputs<kestrel::Image>("image");
  ASSERT_EQ(fa.size(), 3u);
  EXPECT_EQ(fa[2]->encoding, "bgr8");
  EXPECT_EQ(fa[2]->mat.size(), cv::Size(640, 480));
  EXPECT_EQ(cv::norm(fa[2]->mat, fb[0]->mat, cv::NORM_INF), 0.0) << "frame 2 differs";
  EXPECT_GT(cv::norm(fa[0]->mat, fa[1]->mat, cv::NORM_INF), 0.0);
  const auto truth = a.outputs<kestrel::Detections>("truth");
  const auto decoys = a.outputs<kestrel::Detections>("decoys");
  for (int i = 0; i < 3; ++i) {
    // Objects are placed whole inside the frame, or not drawn when the frame is crowded.
    EXPECT_GE(truth[i]->items.size(), 1u);
    EXPECT_LE(truth[i]->items.size(), 3u);
    EXPECT_LE(decoys[i]->items.size(), 2u);
    for (const auto& d : truth[i]->items) {
      EXPECT_EQ(d.label, 0);
      EXPECT_TRUE(d.name == "ring" || d.name == "bullseye" || d.name == "disc") << d.name;
      EXPECT_GE(d.box.x, 0);
      EXPECT_LE(d.box.x + d.box.width, 640);
      // radius_px [14, 44]: a box from 2 * 14 * cos(40 deg) to 2 * 44 pixels, plus the edge.
      EXPECT_GE(std::max(d.box.width, d.box.height), 2 * 14 - 2);
      EXPECT_LE(std::max(d.box.width, d.box.height), 2 * 44 + 4);
    }
    for (const auto& d : decoys[i]->items) EXPECT_EQ(d.label, 1);
  }
  // The truth box covers the object: the frame inside it differs from the ground around.
  const auto& t = truth[0]->items.at(0);
  cv::Mat gray;
  cv::cvtColor(fa[0]->mat, gray, cv::COLOR_BGR2GRAY);
  const cv::Rect box(t.box);
  cv::Scalar mean, sd;
  cv::meanStdDev(gray(box), mean, sd);
  EXPECT_GT(sd[0], 15.0) << "nothing drawn in the truth box";
}

TEST(SyntheticTargets, PatchesAlternateTargetAndOtherAtTheirSize) {
  Harness h("synthetic_targets", {{"mode", "patches"}, {"seed", 3}, {"count", 6}});
  for (int i = 0; i < 7; ++i) h.process();
  EXPECT_TRUE(h.ended());
  const auto images = h.outputs<kestrel::Image>("image");
  const auto labels = h.outputs<kestrel::vision::Label>("label");
  ASSERT_EQ(images.size(), 6u);
  int targets = 0;
  for (std::size_t i = 0; i < 6; ++i) {
    EXPECT_EQ(images[i]->mat.size(), cv::Size(28, 28));
    EXPECT_EQ(images[i]->mat.type(), CV_8UC1);
    EXPECT_EQ(labels[i]->id, int(i % 2 == 0 ? 0 : 1)) << "patch " << i;
    EXPECT_EQ(labels[i]->name, labels[i]->id == 1 ? "target" : "other");
    targets += labels[i]->id == 1;
  }
  EXPECT_EQ(targets, 3);
  EXPECT_THAT(kestrel::test::param_error("synthetic_targets", {{"targets", {4, 2}}}),
              HasSubstr("targets takes [min, max] with min <= max, whole numbers, got [4.0,2.0]"));
}

TEST(HoughCircles, ARingIsProposedAsTheSquareAroundIt) {
  kestrel::Image frame = mono(200, 160, 180);
  cv::circle(frame.mat, {100, 80}, 30, 40, 6, cv::LINE_AA);
  cv::GaussianBlur(frame.mat, frame.mat, {5, 5}, 1.5);
  Harness h("hough_circles", {{"radius_px", {20, 40}}, {"margin", 1.5}});
  h.input("image", frame);
  h.process();
  const auto r = h.outputs<kestrel::Rois>("rois").at(0);
  ASSERT_GE(r->boxes.size(), 1u);
  const cv::Rect& b = r->boxes[0];
  // One of the ring's two edges (r 27 or 33, give or take the blur), times 1.5.
  EXPECT_NEAR(b.x + b.width / 2.0, 100, 2);
  EXPECT_NEAR(b.y + b.height / 2.0, 80, 2);
  EXPECT_EQ(b.width, b.height);
  EXPECT_GE(b.width, 2 * 26 * 1.5);
  EXPECT_LE(b.width, 2 * 34 * 1.5);
  const auto c = h.outputs<kestrel::Detections>("circles").at(0);
  ASSERT_EQ(c->items.size(), r->boxes.size());
  EXPECT_GT(c->items[0].score, 0);
  EXPECT_EQ(h.metrics().at("circles").get<double>(), double(r->boxes.size()));
  EXPECT_THAT(kestrel::test::param_error("hough_circles", {{"radius_px", {40, 20}}}),
              HasSubstr("radius_px is [min, max] with min <= max"));
}

TEST(MomentsFilter, KeepsTheRoundBlobsAndBoxesTheWholeTarget) {
  kestrel::Image frame = mono(400, 120, 170);
  // A ring (as an inner-edge proposal), a square and a blob of letters.
  cv::circle(frame.mat, {60, 60}, 40, 40, -1, cv::LINE_AA);
  cv::circle(frame.mat, {60, 60}, 22, 170, -1, cv::LINE_AA);
  cv::rectangle(frame.mat, {160, 25}, {230, 95}, 40, -1);
  cv::putText(frame.mat, "KX", {270, 85}, cv::FONT_HERSHEY_DUPLEX, 1.8, 40, 8);
  Harness h("moments_filter");
  h.input("image", frame);
  h.input("rois", rois({{38, 38, 44, 44}, {160, 25, 71, 71}, {265, 30, 110, 60}}, {400, 120}));
  h.process();
  const auto kept = h.outputs<kestrel::Rois>("rois").at(0);
  ASSERT_EQ(kept->boxes.size(), 1u);
  // The inner ring's box grew to the outer edge: the ring's 81 px square on its centre.
  const cv::Rect& b = kept->boxes[0];
  EXPECT_NEAR(b.x + b.width / 2.0, 60.5, 1.5);
  EXPECT_NEAR(b.width, 81, 3);
  const auto all = h.outputs<kestrel::Detections>("candidates").at(0);
  ASSERT_EQ(all->items.size(), 3u);
  EXPECT_EQ(all->items[0].label, 0);
  EXPECT_LT(all->items[0].score, 0.05);
  EXPECT_EQ(all->items[1].label, 1);
  EXPECT_NEAR(all->items[1].score, 0.097, 0.02);  // the square: I1 1.097 against 1
  EXPECT_EQ(all->items[2].label, 1);
  EXPECT_EQ(h.metrics().at("kept").get<int>(), 1);
  EXPECT_EQ(h.metrics().at("regions").get<int>(), 3);
  // The ring's outer edge proposed as well: it boxes the same blob, and is merged into the
  // first proposal.
  h.input("image", frame);
  h.input("rois", rois({{38, 38, 44, 44}, {21, 21, 80, 80}}, {400, 120}));
  h.process();
  EXPECT_EQ(h.outputs<kestrel::Rois>("rois").at(1)->boxes.size(), 1u);
  EXPECT_EQ(h.outputs<kestrel::Detections>("candidates").at(1)->items.at(1).name, "merged");
  EXPECT_EQ(h.metrics().at("merged").get<int>(), 1);
  // With a square among the references the square is kept too.
  Harness both("moments_filter", {{"reference", {"ellipse", "square"}}});
  both.input("image", frame);
  both.input("rois", rois({{38, 38, 44, 44}, {160, 25, 71, 71}}, {400, 120}));
  both.process();
  EXPECT_EQ(both.outputs<kestrel::Rois>("rois").at(0)->boxes.size(), 2u);
  EXPECT_THAT(kestrel::test::param_error("moments_filter", {{"reference", {"hexagon"}}}),
              HasSubstr("reference holds 'hexagon': a list of ellipse, square, triangle"));
}

TEST(CropResize, ClipsWhatIsPartlyOutsideSkipsWhatIsWhollyOutside) {
  kestrel::Image frame = mono(100, 80, 0);
  frame.mat(cv::Rect(0, 0, 50, 80)).setTo(200);  // left half bright
  Harness h("crop_resize");
  h.input("image", frame);
  h.input("rois", rois({{-10, 10, 40, 40}, {200, 200, 10, 10}, {40, 20, 20, 20}}, {100, 80}));
  h.process();
  const auto p = h.outputs<kestrel::vision::Patches>("patches").at(0);
  ASSERT_EQ(p->images.size(), 2u);
  EXPECT_EQ(p->rois[0], cv::Rect(0, 10, 30, 40));
  EXPECT_EQ(p->rois[1], cv::Rect(40, 20, 20, 20));
  EXPECT_EQ(p->encoding, "mono8");
  for (const auto& m : p->images) EXPECT_EQ(m.size(), cv::Size(28, 28));
  EXPECT_EQ(p->images[0].at<std::uint8_t>(14, 14), 200);
  // Half bright, half dark: the resize keeps the split in the middle.
  EXPECT_EQ(p->images[1].at<std::uint8_t>(14, 2), 200);
  EXPECT_EQ(p->images[1].at<std::uint8_t>(14, 25), 0);
  EXPECT_FALSE(p->images[0].isSubmatrix());
  EXPECT_EQ(h.metrics().at("skipped").get<int>(), 1);
  EXPECT_DOUBLE_EQ(h.metrics().at("patches").get<double>(), 2.0);
}

TEST(DetectionScore, MatchesBestFirstAtTheIouAndCountsTheRest) {
  Harness h("detection_score", {{"iou", 0.5}});
  // Truth A at (0,0) 10x10, B at (50,0) 10x10. Detections: on A (IoU 0.81), a second on A
  // (a duplicate: false positive), one on nothing; B is missed.
  h.input("truth", boxes({{0, 0, 10, 10}, {50, 0, 10, 10}}));
  h.input("detections", boxes({{1, 1, 9, 9}, {0, 0, 10, 10}, {100, 100, 5, 5}}, {0.5f, 0.9f, 0.7f}));
  h.process();
  auto m = h.metrics();
  EXPECT_EQ(m.at("true_positives").get<int>(), 1);
  EXPECT_EQ(m.at("false_positives").get<int>(), 2);
  EXPECT_EQ(m.at("misses").get<int>(), 1);
  EXPECT_DOUBLE_EQ(m.at("precision").get<double>(), 1.0 / 3);
  EXPECT_DOUBLE_EQ(m.at("recall").get<double>(), 0.5);
  // The best-scored detection took A, with IoU 1.
  EXPECT_DOUBLE_EQ(m.at("mean_iou").get<double>(), 1.0);
  // A frame with nothing true and nothing found changes nothing but the frame count.
  h.input("truth", kestrel::Detections{});
  h.input("detections", kestrel::Detections{});
  h.process();
  EXPECT_EQ(h.metrics().at("frames").get<int>(), 2);
  EXPECT_DOUBLE_EQ(h.metrics().at("recall").get<double>(), 0.5);
}

// circle_targets.json as shipped (the 3-kernel model), uncapped, on its first 40 held-out
// scenes (20 under the sanitizers' Debug build). The bounds leave room below what the full
// 200 scenes score (README: the circle mission).
TEST(CircleMission, ProposalsAndTheCnnFindTheTargetsOfHeldOutScenes) {
#if defined(KESTREL_SANITIZED)
  const int frames = 20;
#else
  const int frames = 40;
#endif
  auto p = kestrel::Pipeline::load(fs::path(KESTREL_SOURCE_DIR) / "graphs" / "circle_targets.json",
                                   kestrel::test::registry(), {"executor.max_fps=0"});
  kestrel::RunOptions o;
  o.stats_interval_s = 0;
  o.frames = frames;
  auto r = p->run(o);
  ASSERT_TRUE(r.ok) << r.error;
  auto metric = [&](const char* node, const char* key) {
    const auto* n = r.find(node);
    EXPECT_NE(n, nullptr) << node;
    return n ? n->metrics.at(key).get<double>() : 0.0;
  };
  EXPECT_EQ(metric("score", "frames"), frames);
  // Each scene holds 1-4 targets: the proposals find nearly all, with look-alikes among them;
  // the CNN keeps the targets and drops the look-alikes.
  EXPECT_GE(metric("score_proposals", "true_positives") + metric("score_proposals", "misses"),
            frames);
  EXPECT_GE(metric("score_proposals", "recall"), 0.95);
  EXPECT_GE(metric("score", "recall"), 0.9);
  EXPECT_GE(metric("score", "precision"), 0.9);
  EXPECT_GE(metric("score", "mean_iou"), 0.75);
  EXPECT_GT(metric("cnn", "items"), 1.0);
}
