// The first plugin's test, on Kestrel's single-node harness: feed a port, read what came out.
#include <gtest/gtest.h>

#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>

// PLUGIN_DIR is the folder of first_plugin.so, an absolute path from CMake (CMakeLists.txt):
// ctest runs a test in the build folder, where a relative "build/plugins" finds nothing.
TEST(Invert, EveryPixelBecomes255MinusIt) {
  kestrel::testing::Harness h("invert", {}, {PLUGIN_DIR});
  h.input("image", kestrel::Image{cv::Mat(2, 2, CV_8UC1, cv::Scalar(10)), "mono8"});
  h.process();
  EXPECT_EQ(h.outputs<kestrel::Image>("image")[0]->mat.at<uchar>(0, 0), 245);
}

TEST(Blend, RefusesAnAlphaOutOfRange) {
  EXPECT_THROW(kestrel::testing::Harness("blend", {{"alpha", 2}}, {PLUGIN_DIR}), kestrel::Error);
}
