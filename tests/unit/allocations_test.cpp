// Buffers that come back: the vision nodes of the cap tracker allocate nothing per frame in
// steady state, their pooled buffers are never written while a reader still shares them, and
// the stateless ones say they may run two calls at once.
#include <gtest/gtest.h>

#include <filesystem>
#include <kestrel/pipeline.hpp>
#include <kestrel/registry.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/ccd.hpp>
#include <kestrel/vision/floor_scene.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "../../core/src/context_access.hpp"
#include "test_util.hpp"

namespace fs = std::filesystem;
namespace kv = kestrel::vision;

namespace {

const fs::path kCapTracker = fs::path(KESTREL_SOURCE_DIR) / "graphs" / "cap_tracker.json";

kestrel::RunResult run_cap_tracker(kestrel::Pipeline& p) {
  kestrel::RunOptions o;
  // allocs_per_packet counts from the sample nearest the middle of the run: sample often, so
  // that the first frames (the pools and buffers growing) fall before it.
  o.stats_interval_s = 0.01;
  return p.run(o);
}

std::unique_ptr<kestrel::Pipeline> cap_tracker(int frames) {
  return kestrel::Pipeline::load(
      kCapTracker, kestrel::test::registry(),
      {"executor.kind=sequential", "executor.max_fps=0", "camera.count=" + std::to_string(frames)});
}

// Every node of the cap tracker emits the same shapes frame after frame (19 windows, 360
// and 200 features, a handful of detections within the vectors' reserve), so each reuses
// its pooled payloads and its work buffers and allocates nothing once warm.
TEST(Allocations, CapTrackerNodesAllocateNothingPerFrame) {
  // Asked first: under a sanitizer the run would take 18 s for nothing.
  if (!kestrel::detail::AllocationCount::active())
    GTEST_SKIP() << "allocations are not attributed in this build";
  auto p = cap_tracker(400);
  auto r = run_cap_tracker(*p);
  ASSERT_TRUE(r.ok) << r.error;
  if (!r.memory_attributed) GTEST_SKIP() << "allocations are not attributed in this build";
  for (const char* id :
       {"gray", "slice", "grid", "windows", "ccd", "pca", "glvq", "cmd", "score"}) {
    const auto* n = r.find(id);
    ASSERT_NE(n, nullptr) << id;
    EXPECT_EQ(n->calls, 400u) << id;
    EXPECT_EQ(n->allocs_per_packet, 0.0) << id;
  }
  // What is left: OpenCV's anti-aliased polygon filling builds its edge lists on the heap
  // (crown, visor: 2 each; the button's convex fill: 1). score sets its metrics at every
  // call: Context::metric finds an existing key by its view, making no string.
  EXPECT_LE(r.find("camera")->allocs_per_packet, 5.0);
  // The run still tracks as before the buffers came back.
  const auto* score = r.find("score");
  ASSERT_NE(score, nullptr);
  EXPECT_EQ(score->metrics.at("frames"), 400);
  EXPECT_GT(score->metrics.at("precision").get<double>(), 0.9);
}

// A reader that keeps a patch or a mask past its packet keeps the pixels it saw: the pooled
// mask behind them is released, not overwritten, while it is shared.
TEST(Allocations, KeptViewsOfPooledFramesStayAsTheyWere) {
  auto p = cap_tracker(60);
  std::vector<cv::Mat> kept_masks, mask_copies, kept_patches, patch_copies;
  p->tap("slice.mask", [&](const kestrel::Packet& pk) {  // sequential: one thread
    if (pk.header.seq % 10 != 3) return;
    auto image = pk.as<kestrel::Image>();
    kept_masks.push_back(image->mat);
    mask_copies.push_back(image->mat.clone());
  });
  p->tap("windows.patches", [&](const kestrel::Packet& pk) {
    if (pk.header.seq % 10 != 5) return;
    auto patches = pk.as<kv::Patches>();
    ASSERT_EQ(patches->images.size(), 19u);
    kept_patches.push_back(patches->images[7]);
    patch_copies.push_back(patches->images[7].clone());
  });
  auto r = run_cap_tracker(*p);
  ASSERT_TRUE(r.ok) << r.error;
  ASSERT_EQ(kept_masks.size(), 6u);
  ASSERT_EQ(kept_patches.size(), 6u);
  for (std::size_t i = 0; i < kept_masks.size(); ++i) {
    EXPECT_EQ(cv::norm(kept_masks[i], mask_copies[i], cv::NORM_INF), 0) << "mask " << i;
    EXPECT_EQ(cv::norm(kept_patches[i], patch_copies[i], cv::NORM_INF), 0) << "patch " << i;
  }
  // Frames differ, so equal content above is not an accident of a still scene.
  EXPECT_GT(cv::norm(mask_copies[0], mask_copies[5], cv::NORM_L1), 0);
}

TEST(Allocations, StatelessNodesAreReentrant) {
  auto registry = kestrel::test::registry();
  for (const char* type :
       {"grayscale", "gray_slice", "grid_check", "crop", "ccd", "flatten", "pca", "glvq"}) {
    const auto* t = registry->find(type);
    ASSERT_NE(t, nullptr) << type;
    EXPECT_TRUE(t->spec.is_reentrant()) << type;
  }
  // Sources, controllers with memory, trainers, evaluators and writers change their state in
  // every call.
  for (const char* type :
       {"synthetic_floor", "image_folder", "test_pattern", "video", "velocity_p", "track_score",
        "glvq_train", "classifier_eval", "jsonl", "image_writer", "video_writer"}) {
    const auto* t = registry->find(type);
    ASSERT_NE(t, nullptr) << type;
    EXPECT_FALSE(t->spec.is_reentrant()) << type;
  }
}

// Masks of every kind: noise, blobs, rings, thin lines, regions inside holes, regions at the
// border, views into a larger mask.
cv::Mat random_mask(cv::RNG& rng, int kind) {
  int rows = 1 + rng.uniform(0, 40), cols = 1 + rng.uniform(0, 40);
  cv::Mat m(rows, cols, CV_8UC1);
  if (kind == 0) {
    rng.fill(m, cv::RNG::UNIFORM, 0, 2);
    m *= 255;
  } else if (kind == 1) {
    cv::Mat f(rows, cols, CV_32F);
    rng.fill(f, cv::RNG::UNIFORM, 0, 1);
    m = f > 0.7;
  } else if (kind == 2) {
    m = 0;
    for (int k = 0; k < 5; ++k) {
      cv::circle(m, {rng.uniform(0, cols), rng.uniform(0, rows)}, rng.uniform(1, 12),
                 cv::Scalar(255), rng.uniform(0, 2) ? cv::FILLED : 2);
    }
  } else {
    cv::Mat f(rows, cols, CV_32F);
    rng.fill(f, cv::RNG::UNIFORM, 0, 1);
    cv::GaussianBlur(f, f, {5, 5}, 1.5);
    m = f > 0.5;
    m.row(0) = 7;  // any non-zero value is white
  }
  if (rows > 4 && cols > 4 && rng.uniform(0, 3) == 0) return m(cv::Rect(1, 1, cols - 3, rows - 2));
  return m;
}

// The allocation-free tracer behind ccd gives what cv::findContours gives: the same contours,
// point for point from the same start, in the same order, so ccd's features and its choice
// among blobs of equal area did not change.
TEST(ExternalContours, MatchOpenCvFindContours) {
  cv::RNG rng(1);
  kv::BlobWork work;  // reused, as a node's scratch is
  for (int t = 0; t < 4000; ++t) {
    cv::Mat mask = random_mask(rng, t % 4);
    std::vector<std::vector<cv::Point>> expected;
    cv::findContours(mask, expected, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
    kv::external_contours(mask, work);
    ASSERT_EQ(work.contours.size(), expected.size()) << "mask " << t;
    for (std::size_t i = 0; i < expected.size(); ++i) {
      auto [begin, end] = work.contours[i];
      std::vector<cv::Point> got(work.points.begin() + begin, work.points.begin() + end);
      ASSERT_EQ(got, expected[i]) << "mask " << t << ", contour " << i;
    }
  }
}

TEST(ExternalContours, EmptyAndFullMasks) {
  kv::BlobWork work;
  kv::external_contours(cv::Mat::zeros(5, 7, CV_8UC1), work);
  EXPECT_TRUE(work.contours.empty());
  kv::external_contours(cv::Mat(3, 4, CV_8UC1, cv::Scalar(1)), work);
  ASSERT_EQ(work.contours.size(), 1u);
  std::vector<cv::Point> got(work.points.begin() + work.contours[0].first,
                             work.points.begin() + work.contours[0].second);
  const std::vector<cv::Point> ring = {{0, 0}, {0, 1}, {0, 2}, {1, 2}, {2, 2},
                                       {3, 2}, {3, 1}, {3, 0}, {2, 0}, {1, 0}};
  EXPECT_EQ(got, ring);  // counter-clockwise on screen from the top-left pixel
  kv::external_contours(cv::Mat(1, 1, CV_8UC1, cv::Scalar(255)), work);
  ASSERT_EQ(work.contours.size(), 1u);
  EXPECT_EQ(work.points[std::size_t(work.contours[0].first)], cv::Point(0, 0));
}

// A frame rendered into the buffers of earlier frames (with and without the cap, another
// gain and noise) is the frame rendered afresh.
TEST(RenderWork, ReusedBuffersRenderTheSameFrames) {
  kv::SceneSettings s;
  s.pixels_per_metre = kv::floor_pixels_per_metre(1.0, 64.0, 176);
  s.seed = 3;
  kv::FloorScene scene(s);
  kv::RenderWork work;
  cv::Mat out;
  const kv::CapPose cap{{0.1, -0.05}, 0.7};
  for (int i = 0; i < 4; ++i) {
    const kv::CapPose* c = i % 2 ? nullptr : &cap;
    cv::Point2d centre(0.02 * i, -0.01 * i);
    double gain = 1.0 + 0.05 * i, noise = i == 3 ? 0.0 : 4.0;
    cv::RNG a(100 + i), b(100 + i);
    cv::Mat fresh = scene.render(centre, {176, 144}, c, gain, noise, a);
    scene.render(centre, {176, 144}, c, gain, noise, b, out, work);
    ASSERT_EQ(out.size(), cv::Size(176, 144));
    ASSERT_EQ(out.type(), CV_8UC3);
    EXPECT_EQ(cv::norm(out, fresh, cv::NORM_INF), 0) << "frame " << i;
  }
}

}  // namespace
