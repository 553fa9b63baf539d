// plugins/preprocessors on the single-node harness.
#include <gtest/gtest.h>

#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <utility>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;

namespace {

TEST(Grayscale, BgrAndRgbUseTheirOwnChannelOrder) {
  Harness h("grayscale");
  cv::Mat blue(2, 2, CV_8UC3, cv::Scalar(255, 0, 0));  // B, G, R
  h.input("image", kestrel::Image{blue, "bgr8"});
  h.process();
  h.input("image", kestrel::Image{blue, "rgb8"});  // the same bytes read as red first
  h.process();
  auto out = h.outputs<kestrel::Image>("image");
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(out[0]->encoding, "mono8");
  EXPECT_EQ(out[0]->mat.at<std::uint8_t>(1, 1), 29);  // 0.114 * 255
  EXPECT_EQ(out[1]->mat.at<std::uint8_t>(1, 1), 76);  // 0.299 * 255
}

TEST(Grayscale, MonoPassesThroughWithoutACopy) {
  Harness h("grayscale");
  auto frame = kestrel::Image{cv::Mat(3, 3, CV_8UC1, cv::Scalar(7)), "mono8"};
  h.input("image", frame);
  h.process();
  EXPECT_EQ(h.outputs<kestrel::Image>("image")[0]->mat.data, frame.mat.data);
  h.input("image", kestrel::Image{cv::Mat(3, 3, CV_32F), "f32"});
  try {
    h.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("grayscale takes bgr8, rgb8 or mono8, not f32"));
  }
}

TEST(GraySlice, KeepsTheBandInclusive) {
  Harness h("gray_slice", {{"low", 10}, {"high", 20}});
  cv::Mat ramp(1, 5, CV_8UC1);
  const std::uint8_t levels[] = {9, 10, 15, 20, 21};
  for (int i = 0; i < 5; ++i) ramp.at<std::uint8_t>(0, i) = levels[i];
  h.input("image", kestrel::Image{ramp, "mono8"});
  h.process();
  auto mask = h.outputs<kestrel::Image>("mask");
  ASSERT_EQ(mask.size(), 1u);
  const std::uint8_t expected[] = {0, 255, 255, 255, 0};
  for (int i = 0; i < 5; ++i) EXPECT_EQ(mask[0]->mat.at<std::uint8_t>(0, i), expected[i]) << i;
}

// Every level, in rows long enough for vector loops and their tails, from a view whose rows
// are not contiguous, for bands at both ends of the range, one level wide and all of it:
// 255 exactly inside the band.
TEST(GraySlice, EveryLevelOfAWideViewIsSlicedAlike) {
  cv::Mat frame(4, 300, CV_8UC1, cv::Scalar(0));
  for (int y = 0; y < 4; ++y) {
    for (int x = 0; x < 300; ++x) frame.at<std::uint8_t>(y, x) = std::uint8_t((x + 37 * y) % 256);
  }
  const cv::Mat view = frame(cv::Rect(3, 1, 283, 3));
  const std::pair<int, int> bands[] = {{10, 20}, {0, 0},   {255, 255}, {77, 77},
                                       {0, 255}, {0, 90}, {200, 255}, {127, 128}};
  for (const auto& [low, high] : bands) {
    Harness h("gray_slice", {{"low", low}, {"high", high}});
    h.input("image", kestrel::Image{view, "mono8"});
    h.process();
    const cv::Mat& m = h.outputs<kestrel::Image>("mask").at(0)->mat;
    ASSERT_EQ(m.size(), view.size());
    int kept = 0;
    for (int y = 0; y < view.rows; ++y) {
      for (int x = 0; x < view.cols; ++x) {
        const int level = view.at<std::uint8_t>(y, x);
        ASSERT_EQ(m.at<std::uint8_t>(y, x), level >= low && level <= high ? 255 : 0)
            << "band " << low << ".." << high << ", level " << level << " at " << x << "," << y;
        kept += m.at<std::uint8_t>(y, x) == 255;
      }
    }
    EXPECT_GE(kept, 3 * (high - low + 1)) << low << ".." << high;  // each row has every level
  }
}

TEST(GraySlice, BadParamsAndInputsAreNamed) {
  EXPECT_THROW(Harness("gray_slice", {{"low", 300}}), kestrel::Error);  // range, as in a graph
  try {
    Harness h("gray_slice", {{"low", 100}, {"high", 50}});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("param 'low': breaks rule 'low <= high': low is 100, high "
                                    "is 50"));
  }
  Harness h("gray_slice");
  h.input("image", kestrel::Image{cv::Mat(2, 2, CV_8UC3), "bgr8"});
  EXPECT_THROW(h.process(), kestrel::Error);
}

}  // namespace
