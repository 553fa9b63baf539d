// synthetic_crack on the single-node harness: frames and masks, patches and labels, params.
#include <gtest/gtest.h>

#include <cmath>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/core.hpp>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;

namespace {

const nlohmann::json kSmall = {{"width", 320}, {"height", 240}, {"seed", 7}};

nlohmann::json with(nlohmann::json p, const nlohmann::json& more) {
  p.update(more);
  return p;
}

bool binary(const cv::Mat& m) {
  cv::Mat neither = (m != 0) & (m != 255);
  return cv::countNonZero(neither) == 0;
}

// The message of the error that constructing synthetic_crack with `p` throws; "" if none.
std::string param_error(const nlohmann::json& p) {
  try {
    Harness h("synthetic_crack", p);
  } catch (const kestrel::Error& e) {
    return e.what();
  }
  return "";
}

TEST(SyntheticCrack, FramesRepeatFromTheSeedWhateverCameBefore) {
  auto p = with(kSmall, {{"count", 3}});
  Harness a("synthetic_crack", p), b("synthetic_crack", p);
  for (int i = 0; i < 4; ++i) a.process();
  EXPECT_TRUE(a.ended());
  // Frame 2 alone, without frames 0 and 1 before it.
  b.set_header({2, 0});
  b.process();
  auto fa = a.outputs<kestrel::Image>("image");
  ASSERT_EQ(fa.size(), 3u);
  EXPECT_EQ(fa[0]->mat.size(), cv::Size(320, 240));
  EXPECT_EQ(fa[0]->encoding, "bgr8");
  EXPECT_EQ(fa[0]->mat.type(), CV_8UC3);
  auto fb = b.outputs<kestrel::Image>("image");
  ASSERT_EQ(fb.size(), 1u);
  EXPECT_EQ(cv::norm(fa[2]->mat, fb[0]->mat, cv::NORM_INF), 0);
  EXPECT_EQ(cv::norm(a.outputs<kestrel::Image>("truth")[2]->mat,
                     b.outputs<kestrel::Image>("truth")[0]->mat, cv::NORM_INF),
            0);
  EXPECT_EQ(cv::norm(a.outputs<kestrel::Image>("distractors")[2]->mat,
                     b.outputs<kestrel::Image>("distractors")[0]->mat, cv::NORM_INF),
            0);
  EXPECT_GT(cv::norm(fa[0]->mat, fa[1]->mat, cv::NORM_L1), 0);

  // Another seed, another surface; mono8 is the same scene in one channel.
  Harness c("synthetic_crack", with(p, {{"seed", 8}}));
  c.process();
  EXPECT_GT(cv::norm(fa[0]->mat, c.outputs<kestrel::Image>("image")[0]->mat, cv::NORM_L1), 0);
  Harness m("synthetic_crack", with(p, {{"encoding", "mono8"}}));
  m.process();
  auto mono = m.outputs<kestrel::Image>("image")[0];
  EXPECT_EQ(mono->encoding, "mono8");
  EXPECT_EQ(mono->mat.type(), CV_8UC1);
  cv::Mat green;
  cv::extractChannel(fa[0]->mat, green, 1);
  EXPECT_EQ(cv::norm(green, mono->mat, cv::NORM_INF), 0);
}

TEST(SyntheticCrack, TruthAndDistractorsAreDisjointMasksAndCracksAreDark) {
  Harness h("synthetic_crack", with(kSmall, {{"encoding", "mono8"}}));
  const int frames = 30;
  for (int i = 0; i < frames; ++i) h.process();
  auto images = h.outputs<kestrel::Image>("image");
  auto truth = h.outputs<kestrel::Image>("truth");
  auto distractors = h.outputs<kestrel::Image>("distractors");
  ASSERT_EQ(truth.size(), std::size_t(frames));
  ASSERT_EQ(distractors.size(), std::size_t(frames));
  double share = 0;
  int without = 0, with_distractors = 0;
  for (int i = 0; i < frames; ++i) {
    const cv::Mat &t = truth[i]->mat, &d = distractors[i]->mat;
    ASSERT_EQ(t.size(), cv::Size(320, 240));
    ASSERT_EQ(d.size(), cv::Size(320, 240));
    EXPECT_EQ(truth[i]->encoding, "mono8");
    EXPECT_TRUE(binary(t) && binary(d)) << i;
    EXPECT_EQ(cv::countNonZero(t & d), 0) << i;
    double s = cv::countNonZero(t) / double(t.total());
    share += s / frames;
    without += s == 0;
    with_distractors += cv::countNonZero(d) > 0;
    if (s > 0) {
      // A crack is darker than the concrete around it, by tens of gray levels.
      double in = cv::mean(images[i]->mat, t)[0], out = cv::mean(images[i]->mat, ~t)[0];
      EXPECT_GT(out - in, 25) << i;
    }
  }
  // cracks_per_frame [0, 3]: about a quarter of the frames have none; cracks cover about 1%
  // of a 320x240 frame (0.9% for this seed).
  EXPECT_GE(without, 3);
  EXPECT_LE(without, 15);
  EXPECT_GT(share, 0.004);
  EXPECT_LT(share, 0.02);
  EXPECT_GE(with_distractors, frames * 2 / 3);
}

TEST(SyntheticCrack, CountsOfCracksAndDistractorsAreObeyed) {
  auto none = with(kSmall, {{"cracks_per_frame", {0, 0}},
                            {"stains", 0},
                            {"joints", 0},
                            {"shadows", 0},
                            {"scratches", 0}});
  Harness plain("synthetic_crack", none);
  Harness cracked("synthetic_crack", with(none, {{"cracks_per_frame", {2, 2}}}));
  Harness stained("synthetic_crack", with(none, {{"stains", 3}}));
  for (int i = 0; i < 8; ++i) {
    plain.process();
    cracked.process();
    stained.process();
  }
  int stained_frames = 0;
  for (int i = 0; i < 8; ++i) {
    EXPECT_EQ(cv::countNonZero(plain.outputs<kestrel::Image>("truth")[i]->mat), 0);
    EXPECT_EQ(cv::countNonZero(plain.outputs<kestrel::Image>("distractors")[i]->mat), 0);
    EXPECT_GT(cv::countNonZero(cracked.outputs<kestrel::Image>("truth")[i]->mat), 100);
    EXPECT_EQ(cv::countNonZero(cracked.outputs<kestrel::Image>("distractors")[i]->mat), 0);
    EXPECT_EQ(cv::countNonZero(stained.outputs<kestrel::Image>("truth")[i]->mat), 0);
    stained_frames += cv::countNonZero(stained.outputs<kestrel::Image>("distractors")[i]->mat) > 0;
  }
  EXPECT_GE(stained_frames, 4);  // 0..3 stains a frame: a quarter of frames none
}

TEST(SyntheticCrack, PatchesAreLabelledByWhatTheyShow) {
  Harness h("synthetic_crack", with(kSmall, {{"mode", "patches"}, {"count", 200}}));
  for (int i = 0; i < 201; ++i) h.process();
  EXPECT_TRUE(h.ended());
  auto images = h.outputs<kestrel::Image>("image");
  auto labels = h.outputs<kestrel::vision::Label>("label");
  auto truth = h.outputs<kestrel::Image>("truth");
  auto distractors = h.outputs<kestrel::Image>("distractors");
  ASSERT_EQ(images.size(), 200u);
  ASSERT_EQ(labels.size(), 200u);
  int cracks = 0, on_distractor = 0;
  for (std::size_t i = 0; i < 200; ++i) {
    ASSERT_EQ(images[i]->mat.size(), cv::Size(64, 64));
    EXPECT_EQ(images[i]->encoding, "mono8");
    EXPECT_EQ(images[i]->mat.type(), CV_8UC1);
    const cv::Mat &t = truth[i]->mat, &d = distractors[i]->mat;
    EXPECT_EQ(cv::countNonZero(t & d), 0) << i;
    if (labels[i]->name == "crack") {
      EXPECT_EQ(labels[i]->id, 0);
      ++cracks;
      // The crack passes within the jitter (6 px per axis, then scaled by up to 1.1 and
      // shifted by 2 px) of the centre.
      double nearest = 1e9;
      for (int y = 0; y < 64; ++y) {
        for (int x = 0; x < 64; ++x) {
          if (t.at<uchar>(y, x)) nearest = std::min(nearest, std::hypot(x - 31.5, y - 31.5));
        }
      }
      EXPECT_LT(nearest, 12.5) << i;
    } else {
      EXPECT_EQ(labels[i]->name, "no_crack");
      EXPECT_EQ(labels[i]->id, 1);
      EXPECT_EQ(cv::countNonZero(t), 0) << i;
      on_distractor += cv::countNonZero(d(cv::Rect(16, 16, 32, 32))) > 0;
    }
  }
  EXPECT_EQ(cracks, 100);  // crack_fraction 0.5, exactly
  // distractor_share 0.6 of the no_crack patches have a distractor near the centre.
  EXPECT_GE(on_distractor, 45);
  EXPECT_LE(on_distractor, 75);

  // Without distractors, a no_crack patch is plain concrete.
  Harness plain(
      "synthetic_crack",
      with(kSmall, {{"mode", "patches"}, {"distractor_share", 0}, {"crack_fraction", 0.25}}));
  for (int i = 0; i < 40; ++i) plain.process();
  auto plain_labels = plain.outputs<kestrel::vision::Label>("label");
  int plain_cracks = 0;
  for (std::size_t i = 0; i < 40; ++i) {
    if (plain_labels[i]->id == 0) {
      ++plain_cracks;
      continue;
    }
    EXPECT_EQ(cv::countNonZero(plain.outputs<kestrel::Image>("distractors")[i]->mat), 0) << i;
  }
  EXPECT_EQ(plain_cracks, 10);
}

TEST(SyntheticCrack, PatchesRepeatFromTheSeedAndAugmentationVariesThem) {
  auto p = with(kSmall, {{"mode", "patches"}, {"patch_size", 48}, {"patch_jitter_px", 4}});
  Harness a("synthetic_crack", p), b("synthetic_crack", p);
  Harness flat("synthetic_crack", with(p, {{"augment", false}}));
  for (int i = 0; i < 6; ++i) {
    a.process();
    b.process();
    flat.process();
  }
  auto pa = a.outputs<kestrel::Image>("image"), pb = b.outputs<kestrel::Image>("image");
  auto pf = flat.outputs<kestrel::Image>("image");
  for (int i = 0; i < 6; ++i) {
    EXPECT_EQ(pa[i]->mat.size(), cv::Size(48, 48));
    EXPECT_EQ(cv::norm(pa[i]->mat, pb[i]->mat, cv::NORM_INF), 0) << i;
    EXPECT_GT(cv::norm(pa[i]->mat, pf[i]->mat, cv::NORM_L1), 0) << i;
  }
}

TEST(SyntheticCrack, ParamsOutOfRangeAreRejectedByName) {
  EXPECT_THAT(param_error({{"width", 8}}), HasSubstr("width"));
  EXPECT_THAT(param_error({{"mode", "video"}}), HasSubstr("mode"));
  EXPECT_THAT(param_error({{"noise_sigma", -1}}), HasSubstr("noise_sigma"));
  EXPECT_THAT(param_error({{"crack_width_px", {0, 3}}}), HasSubstr("crack_width_px"));
  EXPECT_THAT(param_error({{"cracks_per_frame", {3, 1}}}),
              HasSubstr("cracks_per_frame takes [min, max] with min <= max, got [3.0,1.0]"));
  EXPECT_THAT(param_error({{"cracks_per_frame", {1}}}), HasSubstr("cracks_per_frame takes"));
  EXPECT_THAT(param_error({{"cracks_per_frame", {0.5, 2}}}),
              HasSubstr("cracks_per_frame takes whole numbers"));
  EXPECT_THAT(param_error({{"mode", "patches"}, {"patch_size", 32}, {"patch_jitter_px", 10}}),
              HasSubstr("breaks rule 'patches mode: patch_jitter_px <= patch_size / 4': "
                        "patch_jitter_px is 10, patch_size is 32, mode is \"patches\""));
  EXPECT_EQ(param_error({{"patch_size", 32}, {"patch_jitter_px", 10}}), "");  // frames mode
}

}  // namespace
