// The nodes that show and keep what an inspection found: mask_overlay and image_writer's
// `every`.
#include <gtest/gtest.h>

#include <filesystem>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <opencv2/imgcodecs.hpp>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;
namespace fs = std::filesystem;

namespace {

kestrel::Image mono(int w, int h, int value) {
  return {cv::Mat(h, w, CV_8UC1, cv::Scalar(value)), "mono8"};
}

}  // namespace

TEST(MaskOverlay, HitsFalsePositivesAndMissesHaveTheirColours) {
  Harness h("mask_overlay", {{"dim", 0.5}});
  kestrel::Image mask = mono(4, 2, 0), truth = mono(4, 2, 0);
  mask.mat.at<unsigned char>(0, 0) = 255;  // hit
  truth.mat.at<unsigned char>(0, 0) = 255;
  mask.mat.at<unsigned char>(0, 1) = 255;   // false positive
  truth.mat.at<unsigned char>(0, 2) = 255;  // missed
  h.input("image", kestrel::Image{cv::Mat(2, 4, CV_8UC3, cv::Scalar(200, 100, 50)), "bgr8"});
  h.input("mask", mask);
  h.input("truth", truth);
  h.process();
  auto out = h.outputs<kestrel::Image>("image");
  ASSERT_EQ(out.size(), 1u);
  const cv::Mat& m = out[0]->mat;
  EXPECT_EQ(out[0]->encoding, "bgr8");
  EXPECT_EQ(m.at<cv::Vec3b>(0, 0), cv::Vec3b(0, 255, 255));
  EXPECT_EQ(m.at<cv::Vec3b>(0, 1), cv::Vec3b(0, 0, 255));
  EXPECT_EQ(m.at<cv::Vec3b>(0, 2), cv::Vec3b(0, 255, 0));
  // The rest: the frame's gray (BT.601 of 200, 100, 50 is 0.114*200 + 0.587*100 + 0.299*50 =
  // 96.4 -> 96), dimmed by half.
  EXPECT_NEAR(m.at<cv::Vec3b>(1, 3)[0], 48, 1);
  EXPECT_EQ(m.at<cv::Vec3b>(1, 3)[0], m.at<cv::Vec3b>(1, 3)[2]);
}

TEST(MaskOverlay, WithoutTruthTheMaskIsRed) {
  Harness h("mask_overlay");
  kestrel::Image mask = mono(3, 3, 0);
  mask.mat.at<unsigned char>(1, 1) = 255;
  h.input("image", mono(3, 3, 100));
  h.input("mask", mask);
  h.process();
  const cv::Mat& m = h.outputs<kestrel::Image>("image").at(0)->mat;
  EXPECT_EQ(m.at<cv::Vec3b>(1, 1), cv::Vec3b(0, 0, 255));
  EXPECT_EQ(m.at<cv::Vec3b>(0, 0), cv::Vec3b(60, 60, 60));  // 100 * 0.6
}

TEST(MaskOverlay, AMaskOfAnotherSizeIsNamed) {
  Harness h("mask_overlay");
  h.input("image", mono(8, 8, 0));
  h.input("mask", mono(4, 4, 0));
  try {
    h.process();
    FAIL() << "a 4x4 mask on an 8x8 frame was drawn";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("mask must be mono8 of the frame's 8x8, not mono8 4x4"));
  }
}

TEST(ImageWriter, EveryNthSequenceNumberIsWritten) {
  fs::path d = kestrel::test::scratch_dir("writer_every");
  Harness h("image_writer", {{"dir", d.string()}, {"every", 4}});
  for (std::uint64_t seq : {0, 1, 2, 3, 4, 5, 7, 8, 9}) {
    h.set_header({seq, 0});
    h.input("image", mono(4, 4, int(seq)));
    h.process();
  }
  std::vector<std::string> names;
  for (const auto& f : fs::directory_iterator(d)) {
    if (f.path().extension() == ".png") names.push_back(f.path().filename().string());
  }
  std::sort(names.begin(), names.end());
  EXPECT_EQ(names, (std::vector<std::string>{"000000.png", "000004.png", "000008.png"}));
  EXPECT_EQ(cv::imread((d / "000008.png").string(), cv::IMREAD_GRAYSCALE).at<unsigned char>(0, 0),
            8);
  EXPECT_THROW(Harness("image_writer", {{"dir", d.string()}, {"every", 0}}), kestrel::Error);
  fs::remove_all(d);
}
