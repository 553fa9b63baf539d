// segmentation_score on the single-node harness, with hand-made masks and hand-counted scores.
#include <gtest/gtest.h>

#include <fstream>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <opencv2/imgproc.hpp>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;

namespace {

cv::Mat blank() { return cv::Mat(40, 40, CV_8UC1, cv::Scalar(0)); }

// A horizontal line of truth: row 20, columns 5..34 (30 pixels).
cv::Mat line_mask(int row = 20, int from = 5, int to = 34) {
  cv::Mat m = blank();
  m(cv::Range(row, row + 1), cv::Range(from, to + 1)).setTo(255);
  return m;
}

void feed(Harness& h, const cv::Mat& mask, const cv::Mat& truth,
          const cv::Mat* distractors = nullptr) {
  h.input("mask", kestrel::Image{mask, "mono8"});
  h.input("truth", kestrel::Image{truth, "mono8"});
  if (distractors) h.input("distractors", kestrel::Image{*distractors, "mono8"});
  h.process();
}

double metric(Harness& h, const char* name) { return h.metrics()[name].get<double>(); }

TEST(SegmentationScore, PerfectMaskScoresOne) {
  Harness h("segmentation_score");
  feed(h, line_mask(), line_mask());
  EXPECT_DOUBLE_EQ(metric(h, "precision"), 1.0);
  EXPECT_DOUBLE_EQ(metric(h, "recall"), 1.0);
  EXPECT_DOUBLE_EQ(metric(h, "f1"), 1.0);
  EXPECT_DOUBLE_EQ(metric(h, "iou"), 1.0);
  EXPECT_EQ(h.metrics()["mask_px"], 30);
  EXPECT_EQ(h.metrics()["truth_px"], 30);
  EXPECT_EQ(h.metrics()["false_positive_px"], 0);
  EXPECT_EQ(h.metrics()["frames"], 1);
}

TEST(SegmentationScore, AShiftWithinTheToleranceIsNoError) {
  // One pixel down: perfect at tolerance 2 (the default) and 1, disjoint at tolerance 0.
  for (int tolerance : {1, 2}) {
    Harness h("segmentation_score", {{"tolerance_px", tolerance}});
    feed(h, line_mask(21), line_mask());
    EXPECT_DOUBLE_EQ(metric(h, "precision"), 1.0) << tolerance;
    EXPECT_DOUBLE_EQ(metric(h, "recall"), 1.0) << tolerance;
    EXPECT_DOUBLE_EQ(metric(h, "iou"), 1.0) << tolerance;
  }
  Harness exact("segmentation_score", {{"tolerance_px", 0}});
  feed(exact, line_mask(21), line_mask());
  EXPECT_DOUBLE_EQ(metric(exact, "precision"), 0.0);
  EXPECT_DOUBLE_EQ(metric(exact, "recall"), 0.0);
  EXPECT_DOUBLE_EQ(metric(exact, "f1"), 0.0);
  EXPECT_DOUBLE_EQ(metric(exact, "iou"), 0.0);
  // Diagonal (1, 1) is 1.41 px away: within 2, not within 1.
  Harness diagonal("segmentation_score", {{"tolerance_px", 1}});
  cv::Mat dot = blank(), truth = blank();
  dot.at<uchar>(11, 11) = 255;
  truth.at<uchar>(10, 10) = 255;
  feed(diagonal, dot, truth);
  EXPECT_DOUBLE_EQ(metric(diagonal, "precision"), 0.0);
}

TEST(SegmentationScore, HalfTheCrackMissing) {
  // The mask covers columns 5..19 of 5..34: every predicted pixel is right, and the truth
  // pixels within 2 px of one are columns 5..21, 17 of 30.
  Harness h("segmentation_score");
  feed(h, line_mask(20, 5, 19), line_mask());
  EXPECT_DOUBLE_EQ(metric(h, "precision"), 1.0);
  EXPECT_NEAR(metric(h, "recall"), 17.0 / 30, 1e-12);
  EXPECT_NEAR(metric(h, "f1"), 2 * (17.0 / 30) / (1 + 17.0 / 30), 1e-12);
  EXPECT_NEAR(metric(h, "iou"), 17.0 / 30, 1e-12);
  // Tolerance 0: the plain scores, recall and IoU one half.
  Harness exact("segmentation_score", {{"tolerance_px", 0}});
  feed(exact, line_mask(20, 5, 19), line_mask());
  EXPECT_NEAR(metric(exact, "recall"), 0.5, 1e-12);
  EXPECT_NEAR(metric(exact, "iou"), 0.5, 1e-12);
}

TEST(SegmentationScore, FalsePositivesOnDistractorsCountedByObject) {
  // Three distractor objects: A and B squares far from the crack, C a square no false
  // positive comes near. False positives: 3 inside A, 1 a pixel beside B, 2 on bare concrete.
  cv::Mat distractors = blank();
  distractors(cv::Rect(30, 2, 5, 5)).setTo(255);   // A
  distractors(cv::Rect(30, 30, 5, 5)).setTo(255);  // B
  distractors(cv::Rect(2, 2, 5, 5)).setTo(255);    // C
  cv::Mat mask = line_mask();
  mask.at<uchar>(3, 31) = mask.at<uchar>(4, 32) = mask.at<uchar>(5, 33) = 255;  // in A
  mask.at<uchar>(32, 36) = 255;                                                 // by B
  mask.at<uchar>(12, 15) = mask.at<uchar>(28, 15) = 255;                        // neither
  Harness h("segmentation_score");
  feed(h, mask, line_mask(), &distractors);
  EXPECT_EQ(h.metrics()["false_positive_px"], 6);
  EXPECT_EQ(h.metrics()["distractor_fp_px"], 4);
  EXPECT_EQ(h.metrics()["distractor_objects"], 3);
  EXPECT_EQ(h.metrics()["distractor_objects_hit"], 2);
  EXPECT_NEAR(metric(h, "precision"), 30.0 / 36, 1e-12);
  EXPECT_DOUBLE_EQ(metric(h, "recall"), 1.0);
  EXPECT_NEAR(metric(h, "iou"), 30.0 / 36, 1e-12);

  // A predicted pixel near both the crack and a distractor is a true positive, not a hit.
  cv::Mat close = blank();
  close(cv::Rect(10, 22, 5, 3)).setTo(255);  // rows 22..24, 2 px below the crack
  cv::Mat on_crack = line_mask();
  on_crack.at<uchar>(22, 12) = 255;
  Harness both("segmentation_score");
  feed(both, on_crack, line_mask(), &close);
  EXPECT_EQ(both.metrics()["distractor_fp_px"], 0);
  EXPECT_EQ(both.metrics()["distractor_objects_hit"], 0);
  EXPECT_DOUBLE_EQ(metric(both, "precision"), 1.0);
}

TEST(SegmentationScore, EmptyTruthOrMaskEdgeCases) {
  struct Case {
    cv::Mat mask, truth;
    double precision, recall, f1, iou;
  } cases[] = {
      {blank(), blank(), 1, 1, 1, 1},      // nothing to find, nothing found: perfect
      {line_mask(), blank(), 0, 1, 0, 0},  // all false positives
      {blank(), line_mask(), 1, 0, 0, 0},  // all missed
  };
  for (std::size_t i = 0; i < std::size(cases); ++i) {
    Harness h("segmentation_score");
    feed(h, cases[i].mask, cases[i].truth);
    EXPECT_DOUBLE_EQ(metric(h, "precision"), cases[i].precision) << i;
    EXPECT_DOUBLE_EQ(metric(h, "recall"), cases[i].recall) << i;
    EXPECT_DOUBLE_EQ(metric(h, "f1"), cases[i].f1) << i;
    EXPECT_DOUBLE_EQ(metric(h, "iou"), cases[i].iou) << i;
  }
}

TEST(SegmentationScore, OverallScoresSumTheCountsAndTheFileHasAFrameALine) {
  auto dir = kestrel::test::scratch_dir("segmentation_score");
  Harness h("segmentation_score", {{"file", (dir / "frames.jsonl").string()}});
  feed(h, line_mask(), line_mask());       // 30 of 30
  feed(h, blank(), line_mask());           // 0 of 30
  feed(h, line_mask(20, 5, 19), blank());  // 15 false positives, no truth
  EXPECT_EQ(h.metrics()["frames"], 3);
  EXPECT_NEAR(metric(h, "precision"), 30.0 / 45, 1e-12);
  EXPECT_NEAR(metric(h, "recall"), 30.0 / 60, 1e-12);
  EXPECT_NEAR(metric(h, "iou"), 30.0 / (60 + 15), 1e-12);
  EXPECT_NEAR(metric(h, "f1_frame_mean"), 1.0 / 3, 1e-12);
  h.stop();
  std::ifstream in(dir / "frames.jsonl");
  std::vector<nlohmann::json> lines;
  for (std::string line; std::getline(in, line);) lines.push_back(nlohmann::json::parse(line));
  ASSERT_EQ(lines.size(), 3u);
  EXPECT_EQ(lines[1]["seq"], 1);
  EXPECT_EQ(lines[1]["truth_px"], 30);
  EXPECT_DOUBLE_EQ(lines[1]["recall"].get<double>(), 0.0);
  EXPECT_EQ(lines[2]["false_positive_px"], 15);
}

TEST(SegmentationScore, BadInputsAreNamed) {
  Harness h("segmentation_score");
  h.input("mask", kestrel::Image{cv::Mat(40, 40, CV_8UC3, cv::Scalar(0)), "bgr8"});
  h.input("truth", kestrel::Image{blank(), "mono8"});
  try {
    h.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("mask must be mono8"));
  }
  h.input("mask", kestrel::Image{cv::Mat(30, 40, CV_8UC1, cv::Scalar(0)), "mono8"});
  h.input("truth", kestrel::Image{blank(), "mono8"});
  try {
    h.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("mask is 40x30, truth / distractors 40x40"));
  }
  EXPECT_THROW(Harness("segmentation_score", {{"tolerance_px", -1}}), kestrel::Error);
}

}  // namespace
