// crack_segmenter (thesis §2.3, Table 2.5 and Fig 2.22) on the single-node harness: a drawn
// crack on noisy texture, a straight joint beside it, the debug layout, bad params, and the
// synthetic_crack scene's validation frames.
#include <gtest/gtest.h>

#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/crack_scene.hpp>
#include <kestrel/vision/crack_segment.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;
namespace kv = kestrel::vision;

namespace {

// A 640x480 concrete-like frame: gray 150, mottled, with sensor noise; a dark crack that
// wanders across it (3 px wide, 80 gray levels darker) and a straight joint of one width and
// darkness all along (what Fig 2.22's test tells from a crack).
struct Scene {
  cv::Mat image, crack, joint;  // mono8; the two masks 0 / 255
};

// `crossing`: the joint runs down the frame at x = 320, through the crack, instead.
Scene scene(bool crossing = false) {
  Scene s;
  cv::RNG rng(12);
  cv::Mat texture(480, 640, CV_32F), fine(480, 640, CV_32F);
  rng.fill(texture, cv::RNG::NORMAL, 0, 12);
  cv::GaussianBlur(texture, texture, {0, 0}, 6);
  rng.fill(fine, cv::RNG::NORMAL, 0, 5);
  texture = texture * 3 + fine + 150;
  std::vector<cv::Point> path;
  double lateral = 0;
  for (int x = 40; x <= 600; x += 5) {
    lateral = 0.8 * lateral + rng.gaussian(2.0);
    path.emplace_back(x, cvRound(170 + 30 * std::sin(x / 45.0) + lateral));
  }
  s.crack = cv::Mat::zeros(480, 640, CV_8U);
  s.joint = cv::Mat::zeros(480, 640, CV_8U);
  cv::polylines(s.crack, path, false, cv::Scalar(255), 3, cv::LINE_8);
  if (crossing) {
    cv::line(s.joint, {320, 0}, {322, 479}, cv::Scalar(255), 3, cv::LINE_8);
  } else {
    cv::line(s.joint, {0, 380}, {639, 386}, cv::Scalar(255), 3, cv::LINE_8);
  }
  texture.setTo(70, s.crack);
  texture.setTo(80, s.joint);
  cv::GaussianBlur(texture, texture, {3, 3}, 0.7);  // soft edges, as a lens makes
  texture.convertTo(s.image, CV_8U);
  return s;
}

// Share of the set pixels of `truth` within 2 px of a set pixel of `found`.
double recall(const cv::Mat& truth, const cv::Mat& found) {
  cv::Mat near;
  cv::dilate(found, near, cv::getStructuringElement(cv::MORPH_ELLIPSE, {5, 5}));
  return double(cv::countNonZero(truth & near)) / cv::countNonZero(truth);
}

// Set pixels of `found` farther than 2 px from every set pixel of `truth`.
int strays(const cv::Mat& found, const cv::Mat& truth) {
  cv::Mat near;
  cv::dilate(truth, near, cv::getStructuringElement(cv::MORPH_ELLIPSE, {5, 5}));
  return cv::countNonZero(found & ~near);
}

struct Outcome {
  cv::Mat mask;
  std::shared_ptr<const kv::Contours> candidates;
};

Outcome segment(const nlohmann::json& params, const kestrel::Image& image) {
  Harness h("crack_segmenter", params);
  h.unwire("debug");
  h.input("image", image);
  h.process();
  auto masks = h.outputs<kestrel::Image>("mask");
  auto candidates = h.outputs<kv::Contours>("candidates");
  EXPECT_EQ(masks.size(), 1u);
  EXPECT_EQ(candidates.size(), 1u);
  EXPECT_TRUE(h.outputs<kestrel::Image>("debug").empty());  // unwired: not made
  if (masks.empty() || candidates.empty()) return {};
  EXPECT_EQ(masks[0]->encoding, "mono8");
  EXPECT_EQ(masks[0]->mat.size(), image.mat.size());
  return {masks[0]->mat, candidates[0]};
}

// The candidate whose contour box holds most of `where`'s set pixels.
const kv::Contour* candidate_over(const kv::Contours& list, const cv::Mat& where) {
  const kv::Contour* best = nullptr;
  int most = 0;
  for (const auto& c : list.items) {
    const int n = cv::countNonZero(where(c.box));
    if (n > most) most = n, best = &c;
  }
  return best;
}

TEST(CrackSegmenter, ProfileTestKeepsTheCrackAndRejectsTheStraightJoint) {
  const Scene s = scene();
  Outcome r = segment({{"discriminator", "profile"}}, kestrel::Image{s.image, "mono8"});
  ASSERT_FALSE(r.mask.empty());
  EXPECT_GT(recall(s.crack, r.mask), 0.8);
  EXPECT_LT(recall(s.joint, r.mask), 0.05);
  EXPECT_LT(strays(r.mask, s.crack), cv::countNonZero(s.crack) / 10);
  const kv::Contour* crack = candidate_over(*r.candidates, s.crack);
  const kv::Contour* joint = candidate_over(*r.candidates, s.joint);
  ASSERT_NE(crack, nullptr);
  ASSERT_NE(joint, nullptr);
  EXPECT_TRUE(crack->accepted);
  EXPECT_GE(crack->score, 1.0f);  // px of dip wander: profile_threshold
  EXPECT_FALSE(joint->accepted);
  EXPECT_LT(joint->score, 0.5f);
  EXPECT_EQ(r.candidates->frame_size, s.image.size());
}

TEST(CrackSegmenter, ProfileTestRejectsAJointAwayFromWhereACrackCrossesIt) {
  // Crack and joint are one candidate. Judged in profile_cell squares, the joint's pieces
  // away from the crossing are straight; judged whole, the crack's wander passes it all.
  const Scene s = scene(true);
  cv::Mat far = s.joint.clone();
  far(cv::Rect(0, 0, 640, 300)) = 0;  // the crack stays above y = 230
  Outcome cells = segment({}, kestrel::Image{s.image, "mono8"});
  EXPECT_GT(recall(s.crack, cells.mask), 0.8);
  EXPECT_LT(recall(far, cells.mask), 0.05);
  Outcome whole = segment({{"profile_cell", 0}}, kestrel::Image{s.image, "mono8"});
  EXPECT_GT(recall(s.crack, whole.mask), 0.8);
  EXPECT_GT(recall(far, whole.mask), 0.8);
}

TEST(CrackSegmenter, MeanTestKeepsTheCrackAndTheJointAlike) {
  // Eqs (2.3)-(2.4) weigh darkness only: the joint is as dark against its rim as the crack,
  // so it passes too. That is the limit of a threshold that Fig 2.22's test answers.
  const Scene s = scene();
  Outcome r = segment({{"discriminator", "mean"}}, kestrel::Image{s.image, "mono8"});
  ASSERT_FALSE(r.mask.empty());
  EXPECT_GT(recall(s.crack, r.mask), 0.8);
  EXPECT_GT(recall(s.joint, r.mask), 0.8);
  EXPECT_LT(strays(r.mask, s.crack | s.joint), cv::countNonZero(s.crack) / 10);
  const kv::Contour* crack = candidate_over(*r.candidates, s.crack);
  ASSERT_NE(crack, nullptr);
  EXPECT_TRUE(crack->accepted);
  EXPECT_GE(crack->score, 12.0f);  // gray levels of contrast
  // A threshold above the contrast the rim shows rejects everything.
  Outcome strict = segment({{"discriminator", "mean"}, {"mean_threshold", 200.0}},
                           kestrel::Image{s.image, "mono8"});
  EXPECT_EQ(cv::countNonZero(strict.mask), 0);
  for (const auto& c : strict.candidates->items) EXPECT_FALSE(c.accepted);
}

TEST(CrackSegmenter, ColourAndGrayFramesGiveTheSameMask) {
  const Scene s = scene();
  cv::Mat bgr;
  cv::cvtColor(s.image, bgr, cv::COLOR_GRAY2BGR);
  Outcome gray = segment({}, kestrel::Image{s.image, "mono8"});
  Outcome colour = segment({}, kestrel::Image{bgr, "bgr8"});
  EXPECT_EQ(cv::countNonZero(gray.mask != colour.mask), 0);
  EXPECT_GT(cv::countNonZero(gray.mask), 0);
}

TEST(CrackSegmenter, DebugTilesTheStepsInTwoRowsOfFour) {
  const Scene s = scene();
  Harness h("crack_segmenter", {{"debug_scale", 0.25}});
  h.input("image", kestrel::Image{s.image, "mono8"});
  h.process();
  auto debug = h.outputs<kestrel::Image>("debug");
  ASSERT_EQ(debug.size(), 1u);
  EXPECT_EQ(debug[0]->encoding, "bgr8");
  const cv::Mat& tiles = debug[0]->mat;
  ASSERT_EQ(tiles.size(), cv::Size(4 * 160, 2 * 120));
  ASSERT_EQ(tiles.type(), CV_8UC3);
  auto panel = [&](int i) { return tiles(cv::Rect((i % 4) * 160, (i / 4) * 120, 160, 120)); };
  // Panel 0 is the input, gray in all three channels; panel 2 (Otsu) is binary.
  cv::Mat input;
  cv::resize(s.image, input, {160, 120}, 0, 0, cv::INTER_AREA);
  std::vector<cv::Mat> ch;
  cv::split(panel(0), ch);
  EXPECT_LE(cv::norm(ch[1], input, cv::NORM_INF), 1);
  // Panel 7 (result) paints the accepted crack green, at the crack's place.
  cv::Mat green;
  cv::inRange(panel(7), cv::Scalar(0, 200, 0), cv::Scalar(60, 255, 60), green);
  cv::Mat crack_small;
  cv::resize(s.crack, crack_small, {160, 120}, 0, 0, cv::INTER_AREA);
  EXPECT_GT(cv::countNonZero(green & (crack_small > 0)), cv::countNonZero(green) / 2);
  // One panel by name: the frame's size, here step 2's binary image.
  Harness one("crack_segmenter", {{"debug", "otsu"}});
  one.input("image", kestrel::Image{s.image, "mono8"});
  one.process();
  const cv::Mat& otsu = one.outputs<kestrel::Image>("debug")[0]->mat;
  ASSERT_EQ(otsu.size(), s.image.size());
  cv::split(otsu, ch);
  EXPECT_EQ(cv::countNonZero((ch[0] != 0) & (ch[0] != 255)), 0);
  EXPECT_GT(cv::countNonZero(ch[0] & s.crack), cv::countNonZero(s.crack) / 2);
  EXPECT_TRUE(one.metrics().contains("otsu_level"));
  EXPECT_GE(one.metrics()["candidates"].get<int>(), one.metrics()["accepted"].get<int>());
}

TEST(CrackSegmenter, BadParamsAndInputsAreNamed) {
  auto error = [](const nlohmann::json& params) {
    try {
      Harness h("crack_segmenter", params);
    } catch (const kestrel::Error& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_THAT(error({{"erode_size", 4}}), HasSubstr("erode_size (4) must be odd"));
  EXPECT_THAT(error({{"background_size", 10}}), HasSubstr("background_size (10) must be odd or 0"));
  EXPECT_THAT(error({{"open_size", 2}}), HasSubstr("open_size (2) must be odd"));
  EXPECT_THAT(error({{"discriminator", "variance"}}), HasSubstr("discriminator"));
  EXPECT_THAT(error({{"debug", "all"}}), HasSubstr("debug"));
  EXPECT_THAT(error({{"band", 0}}), HasSubstr("band"));
  EXPECT_EQ(error({{"background_size", 0}}), "");  // the thesis's own Otsu on the image
  Harness h("crack_segmenter");
  h.input("image", kestrel::Image{cv::Mat(8, 8, CV_32F, cv::Scalar(0)), "f32"});
  try {
    h.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("crack_segmenter takes mono8, bgr8 or rgb8, not f32"));
  }
}

// The tuning holds on the source's validation seed (201; the held-out seeds 301+ are for
// the README's figures): pixel F1 within 2 px, from counts summed over the frames.
TEST(CrackSegmenter, ScoresOnTheValidationSeed) {
  kv::CrackSceneSettings settings;
  settings.seed = 201;
  kv::CrackScene scene(settings);
  kv::CrackFrame f;
  const cv::Mat disc = cv::getStructuringElement(cv::MORPH_ELLIPSE, {5, 5});
  for (const char* discriminator : {"profile", "mean"}) {
    kv::CrackSegmentSettings s;
    s.discriminator =
        discriminator[0] == 'p' ? kv::CrackDiscriminator::kProfile : kv::CrackDiscriminator::kMean;
    kv::CrackWork work;
    cv::Mat mask, gray, near;
    double predicted = 0, correct = 0, truth = 0, found = 0;
    for (int i = 0; i < 20; ++i) {
      scene.frame(i, true, f);
      cv::cvtColor(f.image, gray, cv::COLOR_BGR2GRAY);
      kv::segment_cracks(gray, f.image, s, work, mask);
      cv::dilate(f.truth, near, disc);
      predicted += cv::countNonZero(mask);
      correct += cv::countNonZero(mask & near);
      cv::dilate(mask, near, disc);
      truth += cv::countNonZero(f.truth);
      found += cv::countNonZero(f.truth & near);
    }
    const double p = correct / predicted, r = found / truth, f1 = 2 * p * r / (p + r);
    EXPECT_GE(f1, discriminator[0] == 'p' ? 0.8 : 0.6) << discriminator << " P " << p << " R " << r;
  }
}

}  // namespace
