// plugins/sources on the single-node harness: synthetic_floor, image_folder, video.
#include <dlfcn.h>
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/library_noise.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgcodecs.hpp>
#include <thread>

#include "log_capture.hpp"
#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;
namespace fs = std::filesystem;

namespace {

cv::Point2f centre(const cv::Rect2f& b) { return {b.x + b.width / 2, b.y + b.height / 2}; }

TEST(SyntheticFloor, RepeatsFromItsSeedAndEndsAfterCount) {
  nlohmann::json p = {{"seed", 4}, {"count", 3}, {"world_m", 4}};
  Harness a("synthetic_floor", p), b("synthetic_floor", p);
  for (int i = 0; i < 4; ++i) {
    a.process();
    b.process();
  }
  auto fa = a.outputs<kestrel::Image>("image"), fb = b.outputs<kestrel::Image>("image");
  ASSERT_EQ(fa.size(), 3u);
  EXPECT_TRUE(a.ended());
  EXPECT_EQ(fa[0]->mat.size(), cv::Size(176, 144));
  EXPECT_EQ(fa[0]->encoding, "bgr8");
  for (int i = 0; i < 3; ++i) EXPECT_EQ(cv::norm(fa[i]->mat, fb[i]->mat, cv::NORM_INF), 0) << i;
  EXPECT_GT(cv::norm(fa[0]->mat, fa[1]->mat, cv::NORM_L1), 0);  // noise and motion differ
  // The camera starts above the cap: its true box is centred in the first frame.
  auto truth = a.outputs<kestrel::Detections>("truth");
  ASSERT_EQ(truth.size(), 3u);
  EXPECT_EQ(truth[0]->items.at(0).name, "cap");
  EXPECT_NEAR(centre(truth[0]->items[0].box).x, 88, 6);
  EXPECT_NEAR(centre(truth[0]->items[0].box).y, 72, 6);
}

TEST(SyntheticFloor, CircleMovesTheCapAtItsSpeed) {
  // 0.2 m/s for 30 ticks at 30 fps: 0.2 m of arc, about 28 px at 1 m altitude and 64 degrees.
  Harness h("synthetic_floor",
            {{"path", "circle"}, {"path_size_m", 0.5}, {"speed_mps", 0.2}, {"world_m", 4}});
  // From frame 1 on, the visor points along the path (frame 0 has no motion yet).
  for (int i = 0; i <= 31; ++i) h.process();
  auto truth = h.outputs<kestrel::Detections>("truth");
  cv::Point2f a = centre(truth[1]->items[0].box), b = centre(truth[31]->items[0].box);
  double ppm = 176 / (2 * std::tan(32 * CV_PI / 180));
  double chord = 2 * 0.5 * std::sin(0.2 / 0.5 / 2) * ppm;
  EXPECT_NEAR(cv::norm(b - a), chord, 4.0);
  EXPECT_LT(b.y, a.y);  // counter-clockwise on screen from the rightmost point: up first
}

TEST(SyntheticFloor, VelocityCommandMovesTheCameraThroughTheLag) {
  // The cap stands still; a forward command moves the camera forward, so the cap slides down
  // the frame; after one time constant the vehicle has reached 63% of the commanded speed.
  Harness h("synthetic_floor",
            {{"path", "still"}, {"response_s", 0.5}, {"world_m", 4}, {"fps", 100}});
  h.process();
  for (int i = 0; i < 50; ++i) {
    h.input("velocity", kestrel::VelocitySetpoint{0.5, 0, 0, 0});
    h.process();
  }
  auto truth = h.outputs<kestrel::Detections>("truth");
  double ppm = 176 / (2 * std::tan(32 * CV_PI / 180));
  // Distance after t = tau under v(t) = V (1 - e^(-t/tau)): V tau e^-1 = 0.5 * 0.5 * 0.368.
  double moved = (centre(truth[50]->items[0].box).y - centre(truth[0]->items[0].box).y) / ppm;
  EXPECT_NEAR(moved, 0.5 * 0.5 * std::exp(-1.0), 0.01);
  EXPECT_NEAR(centre(truth[50]->items[0].box).x, centre(truth[0]->items[0].box).x, 0.01);
}

TEST(SyntheticFloor, PatchesModeLabelsCapsAndOthers) {
  Harness h("synthetic_floor", {{"mode", "patches"}, {"cap_fraction", 0.5}, {"world_m", 6}});
  for (int i = 0; i < 60; ++i) h.process();
  auto images = h.outputs<kestrel::Image>("image");
  auto labels = h.outputs<kestrel::vision::Label>("label");
  auto truth = h.outputs<kestrel::Detections>("truth");
  ASSERT_EQ(labels.size(), 60u);
  int caps = 0;
  for (int i = 0; i < 60; ++i) {
    EXPECT_EQ(images[i]->mat.size(), cv::Size(70, 70));
    bool cap = labels[i]->name == "cap";
    caps += cap;
    EXPECT_EQ(labels[i]->id, cap ? 0 : 1);
    ASSERT_EQ(truth[i]->items.size(), cap ? 1u : 0u);
    if (cap) {  // within the jitter (12 px) of the centre, the visor's shift aside
      EXPECT_LT(cv::norm(centre(truth[i]->items[0].box) - cv::Point2f(35, 35)), 12 * 1.5 + 6);
    }
  }
  EXPECT_GT(caps, 15);
  EXPECT_LT(caps, 45);
  EXPECT_THROW(Harness("synthetic_floor", {{"mode", "patches"}, {"patch_size", 20}}),
               kestrel::Error);
}

TEST(TestPattern, StillSendsFrameZeroOfTheGradientSharedEveryTick) {
  kestrel::testing::Harness h("test_pattern", {{"width", 5},
                                              {"height", 3},
                                              {"pattern", "still"},
                                              {"encoding", "bgr8"},
                                              {"count", 3}});
  for (int i = 0; i < 4; ++i) h.process();
  EXPECT_TRUE(h.ended());
  auto frames = h.outputs<kestrel::Image>("image");
  ASSERT_EQ(frames.size(), 3u);
  EXPECT_EQ(frames[0].get(), frames[2].get());  // one payload, no work a tick
  EXPECT_EQ(frames[0]->encoding, "bgr8");
  ASSERT_EQ(frames[0]->mat.type(), CV_8UC3);
  EXPECT_EQ(frames[0]->mat.at<cv::Vec3b>(2, 4), cv::Vec3b(6, 6, 6));  // x + y
  h.stop();
}

TEST(ImageFolder, ClassesFromFoldersAndCorruptFilesSkippedAndCounted) {
  fs::path d = kestrel::test::scratch_dir("folder");
  fs::create_directories(d / "cap");
  fs::create_directories(d / "other");
  cv::imwrite((d / "cap" / "a.png").string(), cv::Mat(5, 5, CV_8UC3, cv::Scalar(1, 2, 3)));
  cv::imwrite((d / "other" / "b.png").string(), cv::Mat(5, 5, CV_8UC3, cv::Scalar(9, 9, 9)));
  std::ofstream(d / "other" / "broken.png") << "not a png";
  cv::imwrite((d / "other" / "c.png").string(), cv::Mat(5, 5, CV_8UC3, cv::Scalar(7, 7, 7)));
  Harness h("image_folder", {{"dir", d.string()}});
  for (int i = 0; i < 4; ++i) h.process();
  auto labels = h.outputs<kestrel::vision::Label>("label");
  ASSERT_EQ(labels.size(), 3u);
  EXPECT_TRUE(h.ended());
  EXPECT_EQ(labels[0]->name, "cap");
  EXPECT_EQ(labels[0]->id, 0);
  EXPECT_EQ(labels[1]->name, "other");
  EXPECT_EQ(labels[2]->id, 1);
  EXPECT_EQ(h.outputs<kestrel::Image>("image")[2]->mat.at<cv::Vec3b>(0, 0)[0], 7);
  EXPECT_EQ(h.metrics()["skipped"], 1);

  // Shuffled: the same samples in a seed-given order; looping: again after the last.
  Harness s("image_folder", {{"dir", d.string()}, {"shuffle", true}, {"seed", 3}, {"loop", true}});
  for (int i = 0; i < 7; ++i) s.process();
  EXPECT_FALSE(s.ended());
  EXPECT_EQ(s.outputs<kestrel::vision::Label>("label").size(), 7u);

  try {
    Harness bad("image_folder", {{"dir", (d / "nope").string()}});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("nope' is not a folder"));
  }
  fs::remove_all(d);
}

// What a test sees of the process's standard output and error while `fn` runs.
struct Printed {
  std::string out, err;
};
template <class F>
Printed printed(F&& fn) {
  testing::internal::CaptureStdout();
  testing::internal::CaptureStderr();
  fn();
  Printed p;
  p.err = testing::internal::GetCapturedStderr();
  p.out = testing::internal::GetCapturedStdout();
  return p;
}

TEST(ImageFolder, WarnsAboutFilesItIgnoresAndKeepsDecoderNoiseOffTheTerminal) {
  fs::path d = kestrel::test::scratch_dir("folder_noise");
  fs::create_directories(d / "cap" / "deeper" / "still");
  cv::Mat px(16, 16, CV_8UC3, cv::Scalar(1, 2, 3));
  cv::imwrite((d / "cap" / "a.png").string(), px);
  // A PNG cut short in its pixel data: libpng prints "libpng error: Read Error" itself.
  std::vector<unsigned char> png;
  cv::Mat big(64, 64, CV_8UC3);
  cv::RNG(1).fill(big, cv::RNG::UNIFORM, 0, 256);
  cv::imencode(".png", big, png);
  std::ofstream(d / "cap" / "cut.png", std::ios::binary)
      .write(reinterpret_cast<const char*>(png.data()), std::streamsize(png.size() / 2));
  cv::imwrite((d / "top.png").string(), px);                   // beside the class folders
  cv::imwrite((d / "cap" / "deeper" / "b.png").string(), px);  // below a class folder
  cv::imwrite((d / "cap" / "deeper" / "still" / "c.png").string(), px);
  std::ofstream(d / ".hidden") << "not counted";

  Harness h("image_folder", {{"dir", d.string()}});
  auto seen = printed([&] {
    for (int i = 0; i < 3 && !h.ended(); ++i) h.process();
  });
  EXPECT_EQ(h.outputs<kestrel::Image>("image").size(), 1u);
  EXPECT_EQ(h.metrics()["skipped"], 1);
  EXPECT_THAT(seen.out,
              HasSubstr("node 'image_folder' (image_folder): ignored 1 file(s) at the top of '" +
                        d.string() + "' and 2 in folders below the class folders"));
  EXPECT_THAT(seen.out, HasSubstr("skipped '" + (d / "cap" / "cut.png").string() + "'"));
  EXPECT_EQ(seen.err, "");  // no "libpng error: Read Error"
  fs::remove_all(d);
}

TEST(Video, AFileNoBackendOpensGivesKestrelsErrorAndNoBackendNoise) {
  fs::path d = kestrel::test::scratch_dir("video_noise");
  std::ofstream(d / "junk.avi") << std::string(2000, 'x');  // GStreamer: "a text file"
  Harness h("video", {{"file", (d / "junk.avi").string()}});
  std::string error;
  auto seen = printed([&] {
    try {
      h.process();
    } catch (const kestrel::Error& e) {
      error = e.what();
    }
  });
  EXPECT_THAT(error, HasSubstr("cannot open file '" + (d / "junk.avi").string() + "'"));
  EXPECT_EQ(seen.err, "");  // none of GStreamer's and OpenCV's [ WARN ] lines
  EXPECT_THAT(seen.out, testing::Not(HasSubstr("GStreamer")));  // debug is off
  try {
    Harness missing("video", {{"file", (d / "missing.avi").string()}});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("missing.avi"));
  }
  fs::remove_all(d);
}

// GLib's g_log, GLib loaded for it (it stays: GLib is never unloaded); null if it is missing.
using GLog = void (*)(const char*, int, const char*, ...);
GLog glib_log() {
  void* glib = ::dlopen("libglib-2.0.so.0", RTLD_NOW);
  return glib ? reinterpret_cast<GLog>(::dlsym(glib, "g_log")) : nullptr;
}

// GStreamer's streaming threads report with GLib's g_log, from their own threads and after
// the open that started them has returned: those lines go to the log too, not the terminal;
// on a thread inside a capture, to that node's log.
TEST(Video, GlibMessagesFromAnyThreadGoToTheLogAtDebug) {
  const GLog g_log = glib_log();
  ASSERT_NE(g_log, nullptr);
  kestrel::vision::route_glib_messages();  // what each LibraryNoise does first
  constexpr int kCritical = 1 << 3, kWarning = 1 << 4;  // GLogLevelFlags
  // A GStreamer thread of an earlier open may log late here too: the test looks for its lines.
  const std::string critical = "[debug] GStreamer-CRITICAL: test: a critical from thread 1\n";
  const std::string warning = "[debug] GLib-WARNING: test: 3 buffers late\n";
  for (auto level : {spdlog::level::debug, spdlog::level::info}) {
    kestrel::test::LogCapture cap(level);
    auto seen = printed([&] {
      std::thread([&] {
        g_log("GStreamer", kCritical, "test: a %s from thread %d", "critical", 1);
        g_log(nullptr, kWarning, "test: %d buffers late", 3);
      }).join();
    });
    EXPECT_EQ(seen.err, "");
    if (level == spdlog::level::debug) {
      EXPECT_THAT(cap.text(), HasSubstr(critical));
      EXPECT_THAT(cap.text(), HasSubstr(warning));
    } else {
      EXPECT_THAT(cap.text(), testing::Not(HasSubstr("test: ")));
    }
  }
  // Inside a capture, on its thread: the capturing node's line, at the node's own level.
  kestrel::test::LogCapture cap(spdlog::level::info);
  kestrel::NodeLog camera("camera", "video", kestrel::LogLevel::kDebug);
  auto seen = printed([&] {
    kestrel::vision::LibraryNoise quiet(camera, "opening 'clip.avi'");
    g_log("GStreamer", kWarning, "test: %s", "no decoder");
  });
  EXPECT_EQ(seen.err, "");
  EXPECT_THAT(cap.text(), HasSubstr("[debug] node 'camera' (video): opening 'clip.avi': "
                                    "GStreamer-WARNING: test: no decoder\n"));
}

// GLib aborts after a fatal message's handler returns: that line must reach the terminal
// even from inside a capture, whose memory file is never read back then.
TEST(VideoDeathTest, AFatalGlibMessageInsideACaptureReachesTheTerminal) {
  GTEST_FLAG_SET(death_test_style, "threadsafe");  // a fresh child: routing starts in it
  const GLog g_log = glib_log();
  ASSERT_NE(g_log, nullptr);
  kestrel::NodeLog camera("camera", "video");
  EXPECT_DEATH(
      {
        kestrel::vision::route_glib_messages();
        kestrel::vision::LibraryNoise quiet(camera, "opening 'clip.avi'");
        g_log("GStreamer", 1 << 2, "test: %s", "out of memory");  // G_LOG_LEVEL_ERROR
      },
      "GStreamer-ERROR: test: out of memory");
}

TEST(Video, ReadsBackWhatVideoWriterWrote) {
  fs::path d = kestrel::test::scratch_dir("video");
  fs::path file = d / "clip.avi";
  {
    Harness w("video_writer", {{"file", file.string()}, {"fps", 30}});
    for (int i = 0; i < 25; ++i) {
      w.input("image",
              kestrel::Image{cv::Mat(144, 176, CV_8UC3, cv::Scalar(10 * i, 100, 200)), "bgr8"});
      w.process();
    }
    EXPECT_FALSE(fs::exists(file));  // not before the end: written beside, then moved
    w.stop();
  }
  ASSERT_TRUE(fs::exists(file));
  EXPECT_FALSE(fs::exists(d / ".clip.part.avi"));
  Harness r("video", {{"file", file.string()}, {"width", 176}, {"height", 144}});
  while (!r.ended()) r.process();
  auto frames = r.outputs<kestrel::Image>("image");
  ASSERT_EQ(frames.size(), 25u);
  EXPECT_EQ(frames[24]->mat.size(), cv::Size(176, 144));
  EXPECT_NEAR(frames[24]->mat.at<cv::Vec3b>(72, 88)[0], 240, 12);  // MJPEG is lossy

  Harness wrong("video", {{"file", file.string()}, {"width", 640}});
  try {
    wrong.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("frame 0 is 176x144, expected width 640"));
  }
  try {
    Harness tall("video", {{"file", file.string()}, {"height", 480}});
    tall.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("frame 0 is 176x144, expected height 480"));
  }
  try {
    Harness both("video", {{"file", file.string()}, {"width", 640}, {"height", 480}});
    both.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("frame 0 is 176x144, expected 640x480"));
  }
  EXPECT_THROW(Harness("video", {{"file", (d / "none.avi").string()}}), kestrel::Error);
  try {
    Harness none("video", {});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("breaks rule 'exactly one of file, device and pipeline is "
                                    "set': file is \"\", device is -1, pipeline is \"\""));
  }
  fs::remove_all(d);
}

TEST(Video, ACameraThatStopsEndsTheRunWithAnError) {
  // A GStreamer pipeline that delivers three frames and then nothing, like a camera that is
  // unplugged: a live source's end is an error, not an end of stream.
  Harness h("video", {{"pipeline",
                       "videotestsrc num-buffers=3 ! video/x-raw,width=176,height=144 ! "
                       "videoconvert ! video/x-raw,format=BGR ! appsink"},
                      {"width", 176},
                      {"height", 144}});
  for (int i = 0; i < 3; ++i) h.process();
  EXPECT_EQ(h.outputs<kestrel::Image>("image").size(), 3u);
  try {
    h.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("stopped delivering frames after 3 (disconnected?)"));
  }
  EXPECT_FALSE(h.ended());
}

}  // namespace
