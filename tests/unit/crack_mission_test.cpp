// The crack mission's inspection graph end to end: both methods on held-out frames, scored.
#include <gtest/gtest.h>

#include <filesystem>
#include <kestrel/pipeline.hpp>

#include "test_util.hpp"

namespace fs = std::filesystem;

namespace {

const fs::path kGraphs = fs::path(KESTREL_SOURCE_DIR) / "graphs";

}  // namespace

// crack_inspection.json as shipped, on its first 40 held-out frames (20 under the sanitizers'
// Debug build), overlays into a scratch folder. The bounds leave room below what the full 200
// frames score (README: the crack mission), since 40 frames hold fewer cracks.
TEST(CrackMission, InspectionScoresBothMethodsAgainstTheTruth) {
#if defined(KESTREL_SANITIZED)
  const int frames = 20;
#else
  const int frames = 40;
#endif
  fs::path d = kestrel::test::scratch_dir("crack_mission");
  auto p =
      kestrel::Pipeline::load(kGraphs / "crack_inspection.json", kestrel::test::registry(),
                              {"save_profile.dir=" + d.string(), "save_cnn.dir=" + d.string()});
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
  for (const char* score : {"score_mean", "score_profile", "score_cnn"}) {
    SCOPED_TRACE(score);
    EXPECT_EQ(metric(score, "frames"), frames);
    EXPECT_GT(metric(score, "truth_px"), 1000);
  }
  EXPECT_GE(metric("score_profile", "f1"), 0.8);
  EXPECT_GE(metric("score_mean", "f1"), 0.55);
  EXPECT_GE(metric("score_cnn", "f1"), 0.6);
  // The profile test is the discriminator that rejects joints and scratches: fewer of its
  // false positives fall on distractors than the mean test's.
  EXPECT_LT(metric("score_profile", "distractor_fp_px"), metric("score_mean", "distractor_fp_px"));
  // Every 20th frame's overlays, two methods.
  int pngs = 0;
  for (const auto& f : fs::directory_iterator(d)) pngs += f.path().extension() == ".png";
  EXPECT_EQ(pngs, 2 * ((frames + 19) / 20));
  fs::remove_all(d);
}
