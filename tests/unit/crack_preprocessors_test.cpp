// The general image preprocessors (morphology, threshold, blur, canny, contours) on the
// single-node harness, with hand-made images whose answers are known.
#include <gtest/gtest.h>

#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgproc.hpp>
#include <string>

#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;
namespace kv = kestrel::vision;

namespace {

// The single output of `type` with `params` on `image` at output `port`.
cv::Mat run(const std::string& type, const nlohmann::json& params, const kestrel::Image& image,
            const std::string& port = "image") {
  Harness h(type, params);
  h.input("image", image);
  h.process();
  auto out = h.outputs<kestrel::Image>(port);
  EXPECT_EQ(out.size(), 1u);
  return out.empty() ? cv::Mat() : out[0]->mat;
}

kestrel::Image mono(const cv::Mat& m) { return kestrel::Image{m, "mono8"}; }

// A 3x3 white square in the middle of a 9x9 black frame.
cv::Mat square3() {
  cv::Mat m(9, 9, CV_8UC1, cv::Scalar(0));
  m(cv::Rect(3, 3, 3, 3)) = 255;
  return m;
}

std::string param_error(const std::string& type, const nlohmann::json& params) {
  try {
    Harness h(type, params);
  } catch (const kestrel::Error& e) {
    return e.what();
  }
  return "";
}

TEST(Morphology, ErodeAndDilateASquare) {
  cv::Mat eroded = run("morphology", {{"op", "erode"}}, mono(square3()));
  EXPECT_EQ(cv::countNonZero(eroded), 1);
  EXPECT_EQ(eroded.at<std::uint8_t>(4, 4), 255);
  cv::Mat dilated = run("morphology", {{"op", "dilate"}}, mono(square3()));
  EXPECT_EQ(cv::countNonZero(dilated), 25);  // 5x5
  EXPECT_EQ(cv::countNonZero(dilated(cv::Rect(2, 2, 5, 5))), 25);
  // A cross adds one pixel on each side, not the corners: 5x5 less 4.
  EXPECT_EQ(
      cv::countNonZero(run("morphology", {{"op", "dilate"}, {"shape", "cross"}}, mono(square3()))),
      21);
  // Two erosions of a 5x5 square by 3x3 leave its centre; ellipse 5x5 dilates a point to a
  // disc (OpenCV's 5x5 ellipse: rows of 1, 5, 5, 5, 1).
  cv::Mat five(9, 9, CV_8UC1, cv::Scalar(0));
  five(cv::Rect(2, 2, 5, 5)) = 255;
  EXPECT_EQ(cv::countNonZero(run("morphology", {{"op", "erode"}, {"iterations", 2}}, mono(five))),
            1);
  cv::Mat point(9, 9, CV_8UC1, cv::Scalar(0));
  point.at<std::uint8_t>(4, 4) = 255;
  EXPECT_EQ(cv::countNonZero(run(
                "morphology", {{"op", "dilate"}, {"shape", "ellipse"}, {"size", 5}}, mono(point))),
            17);
}

TEST(Morphology, OpenCloseTophatBlackhatGradient) {
  cv::Mat m = square3();
  m.at<std::uint8_t>(0, 8) = 255;  // a speck the opening removes
  cv::Mat opened = run("morphology", {{"op", "open"}}, mono(m));
  EXPECT_EQ(cv::countNonZero(opened), 9);
  EXPECT_EQ(opened.at<std::uint8_t>(0, 8), 0);
  cv::Mat tophat = run("morphology", {{"op", "tophat"}}, mono(m));  // the speck alone
  EXPECT_EQ(cv::countNonZero(tophat), 1);
  EXPECT_EQ(tophat.at<std::uint8_t>(0, 8), 255);
  // A one-pixel dark hole in a bright frame: closing fills it, blackhat shows it.
  cv::Mat bright(9, 9, CV_8UC1, cv::Scalar(200));
  bright.at<std::uint8_t>(4, 4) = 50;
  cv::Mat closed = run("morphology", {{"op", "close"}}, mono(bright));
  EXPECT_EQ(cv::countNonZero(closed != 200), 0);
  cv::Mat blackhat = run("morphology", {{"op", "blackhat"}}, mono(bright));
  EXPECT_EQ(cv::countNonZero(blackhat), 1);
  EXPECT_EQ(blackhat.at<std::uint8_t>(4, 4), 150);
  // gradient = dilate - erode: the 5x5 ring around the centre pixel.
  cv::Mat gradient = run("morphology", {{"op", "gradient"}}, mono(square3()));
  EXPECT_EQ(cv::countNonZero(gradient), 24);
  EXPECT_EQ(gradient.at<std::uint8_t>(4, 4), 0);
}

TEST(Morphology, ColourFramesPerChannelKeepTheirEncoding) {
  cv::Mat bgr(9, 9, CV_8UC3, cv::Scalar(0, 0, 0));
  bgr(cv::Rect(3, 3, 3, 3)) = cv::Scalar(255, 0, 0);  // blue square
  Harness h("morphology", {{"op", "dilate"}});
  h.input("image", kestrel::Image{bgr, "bgr8"});
  h.process();
  auto out = h.outputs<kestrel::Image>("image");
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(out[0]->encoding, "bgr8");
  std::vector<cv::Mat> ch;
  cv::split(out[0]->mat, ch);
  EXPECT_EQ(cv::countNonZero(ch[0]), 25);
  EXPECT_EQ(cv::countNonZero(ch[2]), 0);
}

TEST(Morphology, BadParamsAndInputsAreNamed) {
  EXPECT_THAT(param_error("morphology", {{"size", 4}}), HasSubstr("size (4) must be odd"));
  EXPECT_THAT(param_error("morphology", {{"size", 0}}), HasSubstr("size"));
  EXPECT_THAT(param_error("morphology", {{"op", "thin"}}), HasSubstr("op"));
  EXPECT_THAT(param_error("morphology", {{"shape", "disc"}}), HasSubstr("shape"));
  Harness h("morphology");
  h.input("image", kestrel::Image{cv::Mat(3, 3, CV_32F, cv::Scalar(0)), "f32"});
  try {
    h.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("morphology takes mono8, bgr8 or rgb8, not f32"));
  }
}

// Two triangular clusters centred on 90 and 150, each 40 wide either side, mirror images of
// each other about 120: Otsu's level lies at 120.
cv::Mat bimodal() {
  std::vector<std::uint8_t> v;
  for (int centre : {90, 150}) {
    for (int d = -39; d <= 39; ++d) {
      for (int k = 0; k < 40 - std::abs(d); ++k) v.push_back(static_cast<std::uint8_t>(centre + d));
    }
  }
  return cv::Mat(v, true).reshape(1, 40);
}

TEST(Threshold, OtsuFindsTheValleyOfABimodalImage) {
  cv::Mat img = bimodal();
  Harness h("threshold", {{"method", "otsu"}});
  h.input("image", mono(img));
  h.process();
  const double level = h.metrics()["otsu_level"].get<double>();
  EXPECT_NEAR(level, 120, 2);
  cv::Mat mask = h.outputs<kestrel::Image>("mask")[0]->mat;
  EXPECT_EQ(cv::countNonZero(mask != ((img > level) & 255)), 0);
  EXPECT_EQ(h.outputs<kestrel::Image>("mask")[0]->encoding, "mono8");
  // binary_inv: the dark cluster white.
  cv::Mat inv = run("threshold", {{"type", "binary_inv"}}, mono(img), "mask");
  EXPECT_EQ(cv::countNonZero(inv != ((img <= level) & 255)), 0);
}

TEST(Threshold, FixedLevelAndColourInput) {
  cv::Mat ramp(1, 256, CV_8UC1);
  for (int i = 0; i < 256; ++i) ramp.at<std::uint8_t>(0, i) = static_cast<std::uint8_t>(i);
  cv::Mat mask = run("threshold", {{"method", "fixed"}, {"level", 100}}, mono(ramp), "mask");
  EXPECT_EQ(cv::countNonZero(mask), 155);  // 101..255
  EXPECT_EQ(mask.at<std::uint8_t>(0, 100), 0);
  EXPECT_EQ(mask.at<std::uint8_t>(0, 101), 255);
  // bgr8 goes through gray: pure green 200 is 0.587 * 200 = 117.
  cv::Mat green(2, 2, CV_8UC3, cv::Scalar(0, 200, 0));
  cv::Mat above = run("threshold", {{"method", "fixed"}, {"level", 116}},
                      kestrel::Image{green, "bgr8"}, "mask");
  cv::Mat below = run("threshold", {{"method", "fixed"}, {"level", 118}},
                      kestrel::Image{green, "bgr8"}, "mask");
  EXPECT_EQ(above.type(), CV_8UC1);
  EXPECT_EQ(cv::countNonZero(above), 4);
  EXPECT_EQ(cv::countNonZero(below), 0);
}

TEST(Threshold, AdaptiveFindsADarkDotOnALightingRamp) {
  // A ramp no global level splits, with one pixel 40 below its neighbours. c = 10 keeps
  // out the first column, 4.8 below its replicated-border mean.
  cv::Mat img(21, 21, CV_8UC1);
  for (int y = 0; y < 21; ++y)
    for (int x = 0; x < 21; ++x) img.at<std::uint8_t>(y, x) = static_cast<std::uint8_t>(60 + 8 * x);
  img.at<std::uint8_t>(10, 10) -= 40;
  for (const char* method : {"adaptive_mean", "adaptive_gaussian"}) {
    cv::Mat mask =
        run("threshold", {{"method", method}, {"type", "binary_inv"}, {"block_size", 5}, {"c", 10}},
            mono(img), "mask");
    EXPECT_EQ(cv::countNonZero(mask), 1) << method;
    EXPECT_EQ(mask.at<std::uint8_t>(10, 10), 255) << method;
  }
}

TEST(Threshold, BadParamsAndInputsAreNamed) {
  EXPECT_THAT(param_error("threshold", {{"method", "adaptive_mean"}, {"block_size", 10}}),
              HasSubstr("breaks rule 'block_size is odd with the adaptive methods': block_size is "
                        "10, method is \"adaptive_mean\""));
  EXPECT_EQ(param_error("threshold", {{"method", "otsu"}, {"block_size", 10}}), "");  // unused
  EXPECT_THAT(param_error("threshold", {{"method", "triangle"}}), HasSubstr("method"));
  EXPECT_THAT(param_error("threshold", {{"level", 256}}), HasSubstr("level"));
  Harness h("threshold");
  h.input("image", kestrel::Image{cv::Mat(3, 3, CV_16UC1, cv::Scalar(0)), "mono16"});
  try {
    h.process();
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("threshold takes mono8, bgr8 or rgb8, not mono16"));
  }
}

TEST(Blur, MedianRemovesSaltNoise) {
  cv::Mat img(20, 20, CV_8UC1, cv::Scalar(100));
  for (cv::Point p :
       {cv::Point(3, 4), cv::Point(10, 10), cv::Point(15, 2), cv::Point(0, 0), cv::Point(19, 19)})
    img.at<std::uint8_t>(p) = 255;
  cv::Mat out = run("blur", {{"method", "median"}, {"size", 3}}, mono(img));
  EXPECT_EQ(cv::countNonZero(out != 100), 0);
}

TEST(Blur, GaussianSpreadsAnImpulseByItsKernel) {
  cv::Mat img(11, 11, CV_8UC1, cv::Scalar(0));
  img.at<std::uint8_t>(5, 5) = 255;
  cv::Mat out = run("blur", {{"method", "gaussian"}, {"size", 5}, {"sigma", 1.0}}, mono(img));
  // 1-D kernel of sigma 1, size 5: e^0 / (1 + 2 e^-1/2 + 2 e^-2) = 0.4026; squared, x 255.
  EXPECT_NEAR(out.at<std::uint8_t>(5, 5), 41, 1);
  EXPECT_NEAR(cv::sum(out)[0], 255, 8);  // the kernel sums to 1, less rounding
  EXPECT_EQ(cv::countNonZero(out(cv::Rect(0, 0, 11, 3))), 0);  // 5x5: nothing 3 rows away
  // sigma alone sets the size.
  cv::Mat wide = run("blur", {{"method", "gaussian"}, {"size", 0}, {"sigma", 3.0}}, mono(img));
  EXPECT_GT(cv::countNonZero(wide), 49);
}

TEST(Blur, BilateralKeepsAStepThatGaussianSmears) {
  cv::Mat img(10, 20, CV_8UC1, cv::Scalar(50));
  img(cv::Rect(10, 0, 10, 10)) = 200;
  cv::Mat bilateral =
      run("blur", {{"method", "bilateral"}, {"size", 5}, {"sigma", 2.0}, {"sigma_color", 10.0}},
          mono(img));
  EXPECT_LE(cv::norm(bilateral, img, cv::NORM_INF), 1);
  cv::Mat gauss = run("blur", {{"method", "gaussian"}, {"size", 5}, {"sigma", 2.0}}, mono(img));
  EXPECT_GT(cv::norm(gauss, img, cv::NORM_INF), 20);
  // Colour frames keep their encoding.
  Harness h("blur", {{"method", "median"}, {"size", 3}});
  h.input("image", kestrel::Image{cv::Mat(4, 4, CV_8UC3, cv::Scalar(1, 2, 3)), "rgb8"});
  h.process();
  EXPECT_EQ(h.outputs<kestrel::Image>("image")[0]->encoding, "rgb8");
  EXPECT_EQ(h.outputs<kestrel::Image>("image")[0]->mat.at<cv::Vec3b>(2, 2), cv::Vec3b(1, 2, 3));
}

TEST(Blur, BadParamsAreNamed) {
  EXPECT_THAT(param_error("blur", {{"method", "median"}, {"size", 4}}),
              HasSubstr("breaks rule 'size is odd, or 0 with gaussian and bilateral': size is 4, "
                        "method is \"median\""));
  EXPECT_THAT(param_error("blur", {{"method", "median"}, {"size", 0}}),
              HasSubstr("breaks rule 'size is odd, or 0 with gaussian and bilateral'"));
  EXPECT_THAT(param_error("blur", {{"method", "gaussian"}, {"size", 0}, {"sigma", 0.0}}),
              HasSubstr("breaks rule 'size 0 takes the kernel from sigma: sigma > 0 then': "
                        "size is 0, sigma is 0.0, method is \"gaussian\""));
  EXPECT_EQ(param_error("blur", {{"method", "gaussian"}, {"size", 0}, {"sigma", 1.5}}), "");
  EXPECT_THAT(param_error("blur", {{"method", "bilateral"}, {"sigma", 0.0}}),
              HasSubstr("breaks rule 'bilateral needs sigma > 0 and sigma_color > 0'"));
  EXPECT_THAT(param_error("blur", {{"method", "box"}}), HasSubstr("method"));
}

TEST(Canny, EdgesOfASquareLieOnItsBorder) {
  cv::Mat img(40, 40, CV_8UC1, cv::Scalar(0));
  img(cv::Rect(10, 10, 20, 20)) = 200;
  for (bool l2 : {false, true}) {
    cv::Mat edges =
        run("canny", {{"low", 50}, {"high", 150}, {"l2_gradient", l2}}, mono(img), "edges");
    // One pixel wide along each side (either side of the step), corners may be cut.
    const int n = cv::countNonZero(edges);
    EXPECT_GE(n, 72) << l2;
    EXPECT_LE(n, 84) << l2;
    cv::Mat band(40, 40, CV_8UC1, cv::Scalar(0));
    cv::rectangle(band, cv::Rect(9, 9, 22, 22), cv::Scalar(255), 2);  // rows/cols 9..10, 29..30
    EXPECT_EQ(cv::countNonZero(edges & ~band), 0) << l2;
  }
  // No step above low: no edge.
  cv::Mat faint(40, 40, CV_8UC1, cv::Scalar(0));
  faint(cv::Rect(10, 10, 20, 20)) = 5;
  EXPECT_EQ(cv::countNonZero(run("canny", {}, mono(faint), "edges")), 0);
}

TEST(Canny, BadParamsAreNamed) {
  EXPECT_THAT(param_error("canny", {{"low", 200}, {"high", 100}}),
              HasSubstr("breaks rule 'low <= high': low is 200, high is 100"));
  EXPECT_THAT(param_error("canny", {{"aperture", 4}}), HasSubstr("aperture"));
}

TEST(Contours, CountAreaAndBoxOfRegions) {
  cv::Mat m(30, 30, CV_8UC1, cv::Scalar(0));
  m(cv::Rect(2, 3, 10, 10)) = 255;
  m(cv::Rect(20, 20, 4, 4)) = 255;
  m.at<std::uint8_t>(27, 2) = 255;
  Harness h("contours");
  h.input("mask", mono(m));
  h.process();
  auto out = h.outputs<kv::Contours>("contours");
  ASSERT_EQ(out.size(), 1u);
  ASSERT_EQ(out[0]->items.size(), 3u);
  EXPECT_EQ(out[0]->frame_size, cv::Size(30, 30));
  std::vector<double> areas;
  for (const auto& c : out[0]->items) areas.push_back(c.area);
  EXPECT_THAT(areas, testing::UnorderedElementsAre(81.0, 9.0, 0.0));  // (w-1)(h-1)
  for (const auto& c : out[0]->items) {
    EXPECT_FALSE(c.hole);
    EXPECT_EQ(c.parent, -1);
    if (c.area == 81) {
      EXPECT_EQ(c.box, cv::Rect(2, 3, 10, 10));
      EXPECT_EQ(c.points.size(), 36u);  // every border pixel
    }
  }
  Harness big("contours", {{"min_area", 5.0}});
  big.input("mask", mono(m));
  big.process();
  EXPECT_EQ(big.outputs<kv::Contours>("contours")[0]->items.size(), 2u);
  // The filled mask of what was kept: the pixel is gone, the squares are whole.
  cv::Mat filled = big.outputs<kestrel::Image>("mask")[0]->mat;
  cv::Mat expected = m.clone();
  expected.at<std::uint8_t>(27, 2) = 0;
  EXPECT_EQ(cv::countNonZero(filled != expected), 0);
}

TEST(Contours, HolesInModeAll) {
  cv::Mat m(20, 20, CV_8UC1, cv::Scalar(0));
  m(cv::Rect(2, 2, 12, 12)) = 255;
  m(cv::Rect(6, 6, 4, 4)) = 0;      // a hole
  m.at<std::uint8_t>(7, 7) = 255;   // an island in it
  m(cv::Rect(16, 16, 3, 3)) = 255;  // another region
  Harness h("contours", {{"mode", "all"}});
  h.input("mask", mono(m));
  h.process();
  const auto& items = h.outputs<kv::Contours>("contours")[0]->items;
  ASSERT_EQ(items.size(), 4u);
  int holes = 0;
  for (const auto& c : items) {
    if (!c.hole) {
      EXPECT_EQ(c.parent, -1);
      continue;
    }
    ++holes;
    ASSERT_GE(c.parent, 0);
    EXPECT_EQ(items[c.parent].box, cv::Rect(2, 2, 12, 12));
    EXPECT_FALSE(items[c.parent].hole);
  }
  EXPECT_EQ(holes, 1);
  // Filled again, holes and island included, the mask is the input.
  EXPECT_EQ(cv::countNonZero(h.outputs<kestrel::Image>("mask")[0]->mat != m), 0);
  // external: the region's outer border only, the hole filled in.
  Harness e("contours", {{"mode", "external"}});
  e.input("mask", kestrel::Image{[&] {
                                   cv::Mat bgr;
                                   cv::cvtColor(m, bgr, cv::COLOR_GRAY2BGR);
                                   return bgr;
                                 }(),
                                 "bgr8"});
  e.process();
  EXPECT_EQ(e.outputs<kv::Contours>("contours")[0]->items.size(), 2u);
  EXPECT_EQ(cv::countNonZero(e.outputs<kestrel::Image>("mask")[0]->mat), 144 + 9);
}

TEST(Contours, UnwiredMaskIsNotMade) {
  Harness h("contours");
  h.unwire("mask");
  h.input("mask", mono(square3()));
  h.process();
  EXPECT_EQ(h.outputs<kv::Contours>("contours")[0]->items.size(), 1u);
  EXPECT_TRUE(h.outputs<kestrel::Image>("mask").empty());
  EXPECT_THAT(param_error("contours", {{"mode", "tree"}}), HasSubstr("mode"));
  EXPECT_THAT(param_error("contours", {{"min_area", -1}}), HasSubstr("min_area"));
}

// None keeps state between frames (their buffers are per context), so the pool executor may
// run two frames through one of them at once.
TEST(CrackPreprocessors, AreReentrant) {
  auto registry = kestrel::test::registry();
  for (const char* type :
       {"morphology", "threshold", "blur", "canny", "contours", "crack_segmenter"}) {
    const auto* t = registry->find(type);
    ASSERT_NE(t, nullptr) << type;
    EXPECT_TRUE(t->spec.is_reentrant()) << type;
  }
}

}  // namespace
