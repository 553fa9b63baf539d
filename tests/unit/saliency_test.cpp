// The saliency node (thesis §2.1) on the single-node harness: a bright disc on a textured
// background is what both methods find, the mask covers it and the rois box it; fine_grained
// has no OpenCL path, which validate says.
#include <gtest/gtest.h>

#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <opencv2/imgproc.hpp>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;

namespace {

// 160x120 mono8: a fine random texture (gray 70..130, fixed seed) and a disc of radius 8 at
// (110, 50), gray 230. (Spectral residual marks what stands out of the spectrum's trend: a
// larger disc is a low-frequency blob whose rim alone is salient; at radius 16 the mask
// covers 59% of it, a ring.)
const cv::Point kCentre{110, 50};
constexpr int kRadius = 8;
cv::Mat disc_on_texture() {
  cv::Mat m(120, 160, CV_8UC1);
  cv::RNG rng(11);
  rng.fill(m, cv::RNG::UNIFORM, 70, 131);
  cv::circle(m, kCentre, kRadius, cv::Scalar(230), cv::FILLED);
  return m;
}

struct Found {
  double disc_covered;     // share of the disc's pixels in the mask
  double outside;          // share of the other pixels in the mask
  double map_in, map_out;  // mean map inside the disc and outside it
};
Found found(const cv::Mat& map, const cv::Mat& mask) {
  cv::Mat disc = cv::Mat::zeros(map.size(), CV_8UC1);
  cv::circle(disc, kCentre, kRadius, cv::Scalar(255), cv::FILLED);
  const double n_disc = cv::countNonZero(disc);
  const double n_out = static_cast<double>(disc.total()) - n_disc;
  cv::Mat both, rest;
  cv::bitwise_and(mask, disc, both);
  cv::bitwise_and(mask, ~disc, rest);
  return {cv::countNonZero(both) / n_disc, cv::countNonZero(rest) / n_out, cv::mean(map, disc)[0],
          cv::mean(map, ~disc)[0]};
}

void check_method(const std::string& method, double covered, double outside, double contrast) {
  Harness h("saliency", {{"method", method}});
  const cv::Mat frame = disc_on_texture();
  h.input("image", kestrel::Image{frame, "mono8"});
  h.process();
  auto map = h.outputs<kestrel::Image>("map");
  auto mask = h.outputs<kestrel::Image>("mask");
  auto rois = h.outputs<kestrel::Rois>("rois");
  ASSERT_EQ(map.size(), 1u);
  ASSERT_EQ(mask.size(), 1u);
  ASSERT_EQ(rois.size(), 1u);
  EXPECT_EQ(map[0]->encoding, "mono8");
  EXPECT_EQ(map[0]->mat.size(), frame.size());
  EXPECT_EQ(mask[0]->mat.type(), CV_8UC1);
  double lo, hi;
  cv::minMaxLoc(mask[0]->mat, &lo, &hi);
  EXPECT_EQ(lo, 0);
  EXPECT_EQ(hi, 255);
  const Found f = found(map[0]->mat, mask[0]->mat);
  EXPECT_GE(f.disc_covered, covered) << method;
  EXPECT_LE(f.outside, outside) << method;
  EXPECT_GT(f.map_in, contrast * f.map_out) << method;
  // The disc's centre lies in one of the boxes; the frame size travels with them.
  EXPECT_EQ(rois[0]->frame_size, frame.size());
  bool boxed = false;
  for (const cv::Rect& r : rois[0]->boxes) boxed = boxed || r.contains(kCentre);
  EXPECT_TRUE(boxed) << method;
}

// Measured (OpenCV 4.6 contrib): the mask covers the whole disc and 0.65% of the rest; the
// map's mean is 174.6 on the disc, 20.7 off it.
TEST(Saliency, SpectralResidualFindsABrightDiscOnTexture) {
  check_method("spectral_residual", 0.99, 0.02, 6);
}

// Measured: the whole disc, and 23% of the rest (the per-pixel texture is salient at the
// finest centre-surround scale); the map's mean 225.9 on the disc, 36.5 off it.
TEST(Saliency, FineGrainedFindsABrightDiscOnTexture) { check_method("fine_grained", 0.99, 0.3, 5); }

TEST(Saliency, ColourFramesAreConvertedAndKeepTheirSize) {
  Harness h("saliency");
  cv::Mat bgr;
  cv::cvtColor(disc_on_texture(), bgr, cv::COLOR_GRAY2BGR);
  h.input("image", kestrel::Image{bgr, "bgr8"});
  h.process();
  auto map = h.outputs<kestrel::Image>("map");
  ASSERT_EQ(map.size(), 1u);
  EXPECT_EQ(map[0]->mat.size(), bgr.size());
  EXPECT_EQ(map[0]->mat.type(), CV_8UC1);
  EXPECT_GE(map[0]->mat.at<std::uint8_t>(kCentre), 150);  // 192 measured; the rest's mean: 21
  EXPECT_EQ(h.outputs<kestrel::Image>("mask")[0]->mat.at<std::uint8_t>(kCentre), 255);
}

TEST(Saliency, FineGrainedWithOpenclIsRefusedAtValidate) {
  try {
    Harness h("saliency", {{"method", "fine_grained"}, {"device", "opencl"}});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("breaks rule 'device opencl: method spectral_residual "
                                    "(fine_grained has no OpenCL path)'"));
  }
  EXPECT_THROW(Harness("saliency", {{"method", "itti"}}), kestrel::Error);
}

}  // namespace
