// The single-node harness, exercised on the test nodes and on the shipped source plugin.
#include <gtest/gtest.h>

#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>

#include "../plugins/testnodes/test_value.hpp"
#include "test_util.hpp"

using kestrel::testing::Harness;
using testing::HasSubstr;

namespace {

TEST(Harness, FeedsPortsAndCollectsOutputs) {
  Harness h("test_scale", {{"factor", 3.0}, {"offset", 1}});
  for (int v : {1, 2, 5}) {
    h.input("value", kestrel_test::Value{v});
    h.process();
  }
  auto out = h.outputs<kestrel_test::Value>("value");
  ASSERT_EQ(out.size(), 3u);
  EXPECT_EQ(out[0]->v, 4);
  EXPECT_EQ(out[1]->v, 7);
  EXPECT_EQ(out[2]->v, 16);
  EXPECT_EQ(h.packets("value")[2].header.seq, 2u);  // calls are numbered from 0
}

TEST(Harness, TwoInputsAndAHeader) {
  Harness h("test_add");
  h.set_header({41, 1000});
  h.input("a", kestrel_test::Value{2});
  h.input("b", kestrel_test::Value{40});
  h.process();
  auto p = h.packets("sum");
  ASSERT_EQ(p.size(), 1u);
  EXPECT_EQ(p[0].as<kestrel_test::Value>()->v, 42);
  EXPECT_EQ(p[0].header.seq, 41u);
  EXPECT_EQ(p[0].header.capture_ns, 1000);
}

TEST(Harness, SourceEndsItsStream) {
  Harness h("test_counter", {{"count", 2}, {"width", 8}, {"height", 4}});
  for (int i = 0; i < 3 && !h.ended(); ++i) h.process();
  EXPECT_TRUE(h.ended());
  auto frames = h.outputs<kestrel::Image>("image");
  ASSERT_EQ(frames.size(), 2u);
  EXPECT_EQ(frames[0]->mat.size(), cv::Size(8, 4));
  EXPECT_EQ(frames[0].get(), frames[1].get());  // one shared frame
}

TEST(Harness, ParamsAreCheckedAsInAGraph) {
  try {
    Harness h("test_scale", {{"factor", 5000}});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(
        e.what(),
        HasSubstr(
            "node 'test_scale': param 'factor': expected a number in [-1000, 1000], got 5000"));
  }
  try {
    Harness h("test_scal");
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("unknown node type 'test_scal' (did you mean 'test_scale'?)"));
  }
  Harness h("test_scale");
  EXPECT_THROW(h.input("value", kestrel::Image{}), kestrel::Error);  // wrong payload type
  EXPECT_THROW(h.input("nope", kestrel_test::Value{1}), kestrel::Error);
}

TEST(Harness, EmptyBracesMeanNoParamsAndOutputsCanBeUnwired) {
  // `{}` is JSON null, not an object: the SDK README's first test writes it so.
  Harness h("test_scale", {}, {});
  h.input("value", kestrel_test::Value{4});
  h.process();
  EXPECT_EQ(h.outputs<kestrel_test::Value>("value").at(0)->v, 4);  // factor 1, offset 0
  Harness object("test_scale", nlohmann::json::object());
  try {
    Harness array("test_scale", nlohmann::json::array());
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("params must be an object"));
  }
  EXPECT_THROW(h.unwire("value"), kestrel::Error);  // after the first process
  Harness u("test_scale");
  EXPECT_THROW(u.unwire("nope"), kestrel::Error);
  u.unwire("value");
}

TEST(Harness, ExceptionsReachTheTestAndMetricsAreRead) {
  Harness boom("test_throw", {{"every", 2}, {"message", "second frame"}});
  boom.input("image", kestrel::Image{cv::Mat(2, 2, CV_8UC1), "mono8"});
  boom.process();
  boom.input("image", kestrel::Image{cv::Mat(2, 2, CV_8UC1), "mono8"});
  EXPECT_THROW(boom.process(), std::runtime_error);
  EXPECT_EQ(boom.outputs<kestrel::Image>("image").size(), 1u);

  Harness hold("test_hold");
  hold.input("blob", kestrel_test::Blob{});
  hold.process();
  EXPECT_EQ(hold.metrics()["held"], 1);
}

// plugins/sources: test_pattern.
TEST(TestPattern, GradientShiftsBySpeedPerFrame) {
  Harness h("test_pattern", {{"width", 300}, {"height", 2}, {"count", 3}, {"speed", 10}});
  while (!h.ended()) h.process();
  auto f = h.outputs<kestrel::Image>("image");
  ASSERT_EQ(f.size(), 3u);
  EXPECT_EQ(f[0]->encoding, "mono8");
  EXPECT_EQ(f[0]->mat.at<std::uint8_t>(0, 0), 0);
  EXPECT_EQ(f[0]->mat.at<std::uint8_t>(1, 299), 300 % 256);
  EXPECT_EQ(f[2]->mat.at<std::uint8_t>(1, 299), (300 + 20) % 256);  // wraps modulo 256
  EXPECT_EQ(f[1]->mat.at<std::uint8_t>(0, 250), (250 + 10) % 256);
}

TEST(TestPattern, CheckerSwapsAndBgr) {
  Harness h("test_pattern",
            {{"width", 16}, {"height", 8}, {"pattern", "checker"}, {"encoding", "bgr8"}});
  h.process();
  h.process();
  auto f = h.outputs<kestrel::Image>("image");
  ASSERT_EQ(f.size(), 2u);
  EXPECT_EQ(f[0]->mat.type(), CV_8UC3);
  EXPECT_EQ(f[0]->mat.at<cv::Vec3b>(0, 0), cv::Vec3b(0, 0, 0));
  EXPECT_EQ(f[0]->mat.at<cv::Vec3b>(0, 8), cv::Vec3b(255, 255, 255));
  EXPECT_EQ(f[1]->mat.at<cv::Vec3b>(0, 0), cv::Vec3b(255, 255, 255));  // swapped
  EXPECT_FALSE(h.ended());                                             // count 0: endless
}

}  // namespace
