// The contracts the mission plugins declare: the caps of their ports as validate works them
// out from params (encodings, sizes, feature lengths read from a model file), and which
// params may change while a graph runs.
#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <kestrel/graph.hpp>
#include <kestrel/params.hpp>
#include <kestrel/pipeline.hpp>
#include <kestrel/types.hpp>
#include <map>
#include <opencv2/core.hpp>
#include <set>

#include "test_util.hpp"

namespace {

using ::testing::ElementsAre;
using ::testing::HasSubstr;

const std::string kModel = std::string(KESTREL_SOURCE_DIR) + "/graphs/models/cap_glvq.json";

std::string replace(std::string s, const std::string& from, const std::string& to) {
  s.replace(s.find(from), from.size(), to);
  return s;
}

const kestrel::Spec& spec(const std::string& type) {
  const kestrel::NodeType* t = kestrel::test::registry()->find(type);
  if (!t) throw std::runtime_error("no node type " + type);
  return t->spec;
}

// The caps a port declares for `given` params, checked and filled in as validate does.
kestrel::Caps caps(const std::string& type, const std::string& port, bool output,
                   const nlohmann::json& given = nlohmann::json::object()) {
  const kestrel::Spec& s = spec(type);
  const kestrel::PortSpec* p = output ? s.find_output(port) : s.find_input(port);
  if (!p) throw std::runtime_error(type + " has no port " + port);
  return p->caps(kestrel::Params(type, kestrel::resolve_params(s, given, type, ".")));
}
kestrel::Caps out(const std::string& type, const std::string& port,
                  const nlohmann::json& given = nlohmann::json::object()) {
  return caps(type, port, true, given);
}
kestrel::Caps in(const std::string& type, const std::string& port,
                 const nlohmann::json& given = nlohmann::json::object()) {
  return caps(type, port, false, given);
}

TEST(PluginContracts, SourcesTakeEncodingAndSizeFromTheirParams) {
  auto c = out("test_pattern", "image", {{"width", 176}, {"height", 144}, {"encoding", "bgr8"}});
  EXPECT_THAT(c.encodings, ElementsAre("bgr8"));
  EXPECT_EQ(c.width, 176);
  EXPECT_EQ(c.height, 144);

  c = out("synthetic_floor", "image", {{"encoding", "mono8"}});
  EXPECT_THAT(c.encodings, ElementsAre("mono8"));
  EXPECT_EQ(c.width, 176);
  EXPECT_EQ(c.height, 144);
  c = out("synthetic_floor", "image", {{"mode", "patches"}, {"patch_size", 80}});
  EXPECT_THAT(c.encodings, ElementsAre("bgr8"));
  EXPECT_EQ(c.width, 80);
  EXPECT_EQ(c.height, 80);

  // Patches are mono8 whatever `encoding` says; the masks have the image's size.
  c = out("synthetic_crack", "image", {{"mode", "patches"}, {"encoding", "bgr8"}});
  EXPECT_THAT(c.encodings, ElementsAre("mono8"));
  EXPECT_EQ(c.width, 64);
  c = out("synthetic_crack", "truth", {{"width", 320}, {"height", 240}});
  EXPECT_THAT(c.encodings, ElementsAre("mono8"));
  EXPECT_EQ(c.width, 320);
  EXPECT_EQ(c.height, 240);
  EXPECT_THAT(out("synthetic_crack", "image").encodings, ElementsAre("bgr8"));

  // A data set's images have their files' sizes: only the encoding is known.
  c = out("image_folder", "image", {{"dir", "."}, {"color", "gray"}});
  EXPECT_THAT(c.encodings, ElementsAre("mono8"));
  EXPECT_EQ(c.width, 0);
  c = out("video", "image", {{"device", 0}, {"width", 176}, {"height", 144}});
  EXPECT_THAT(c.encodings, ElementsAre("bgr8"));
  EXPECT_EQ(c.width, 176);
  EXPECT_EQ(c.height, 144);
  c = out("video", "image", {{"device", 0}, {"width", 176}, {"encoding", "mono8"}});
  EXPECT_THAT(c.encodings, ElementsAre("mono8"));
  EXPECT_EQ(c.width, 0);  // a size is declared whole or not at all
}

TEST(PluginContracts, FiltersFollowTheirInput) {
  const kestrel::Spec& slice = spec("gray_slice");
  EXPECT_THAT(slice.find_input("image")->encoding_list, ElementsAre("mono8"));
  EXPECT_EQ(slice.find_output("mask")->follows_input, "image");
  EXPECT_THAT(slice.find_output("mask")->encoding_list, ElementsAre("mono8"));
  // Same encoding and size as the input: nothing of their own.
  for (const char* type : {"blur", "morphology"}) {
    const kestrel::PortSpec* o = spec(type).find_output("image");
    EXPECT_EQ(o->follows_input, "image") << type;
    EXPECT_TRUE(o->encoding_list.empty()) << type;
    EXPECT_THAT(spec(type).find_input("image")->encoding_list, ElementsAre("mono8", "bgr8", "rgb8"))
        << type;
  }
  EXPECT_THAT(spec("grayscale").find_output("image")->encoding_list, ElementsAre("mono8"));
  EXPECT_THAT(spec("mask_overlay").find_output("image")->encoding_list, ElementsAre("bgr8"));
  EXPECT_EQ(spec("crop").find_output("patches")->follows_input, "image");
  EXPECT_FALSE(spec("crop").find_output("patches")->keeps_size);  // regions, not the frame
  EXPECT_THAT(in("ccd", "patches").encodings, ElementsAre("mono8"));
  EXPECT_THAT(in("segmentation_score", "truth").encodings, ElementsAre("mono8"));
}

TEST(PluginContracts, FeatureLengthsComeFromParamsAndTheModelFile) {
  EXPECT_EQ(out("ccd", "features").length, 360);
  EXPECT_EQ(out("ccd", "features", {{"bins", 90}}).length, 90);

  // The shipped model: 360 ccd values in, 200 components, prototypes of 200.
  const nlohmann::json model = {{"model", kModel}};
  EXPECT_EQ(in("pca", "features", model).length, 360);
  EXPECT_EQ(out("pca", "features", model).length, 200);  // components 0: all it holds
  EXPECT_EQ(out("pca", "features", {{"model", kModel}, {"components", 20}}).length, 20);
  EXPECT_EQ(in("glvq", "features", model).length, 200);
  try {
    out("pca", "features", {{"model", kModel}, {"components", 5000}});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("components 5000 exceeds the 200 of model '" + kModel + "'"));
  }
}

// The declarations at work in graphs: what would fail at the first frame fails at validate,
// through the nodes that pass an image or its encoding on.
TEST(PluginContracts, AColourCameraTwoFiltersBeforeGraySliceFailsAtValidate) {
  const std::string graph = R"({"nodes": [
    {"id": "camera", "type": "synthetic_floor", "params": {"count": 2}},
    {"id": "smooth", "type": "blur", "inputs": {"image": "camera.image"}},
    {"id": "open", "type": "morphology", "inputs": {"image": "smooth.image"}},
    {"id": "slice", "type": "gray_slice", "inputs": {"image": "open.image"}}
  ]})";
  EXPECT_THAT(kestrel::test::graph_error(graph),
              HasSubstr("g.json:5:63: /nodes/3/inputs/image: 'slice.image' takes mono8, but gets "
                        "bgr8 from 'camera.image' (g.json:2:5: /nodes/0), passed on by 'smooth' "
                        "and 'open'"));
  // A mono8 camera, or a grayscale on the way, and it validates.
  EXPECT_EQ(kestrel::test::graph_error(
                replace(graph, "{\"count\": 2}", "{\"count\": 2, \"encoding\": \"mono8\"}")),
            "");
  EXPECT_EQ(
      kestrel::test::graph_error(replace(graph, "\"type\": \"blur\"", "\"type\": \"grayscale\"")),
      "");
}

TEST(PluginContracts, FeatureLengthsThatDisagreeFailAtValidate) {
  auto graph = [](int bins, int components) {
    return R"({"nodes": [
    {"id": "camera", "type": "synthetic_floor", "params": {"count": 2}},
    {"id": "gray", "type": "grayscale", "inputs": {"image": "camera.image"}},
    {"id": "slice", "type": "gray_slice", "inputs": {"image": "gray.image"}},
    {"id": "windows", "type": "crop", "inputs": {"image": "slice.mask"}},
    {"id": "ccd", "type": "ccd", "inputs": {"patches": "windows.patches"},
     "params": {"bins": )" +
           std::to_string(bins) + R"(}},
    {"id": "pca", "type": "pca", "inputs": {"features": "ccd.features"},
     "params": {"model": ")" +
           kModel + R"(", "components": )" + std::to_string(components) + R"(}},
    {"id": "glvq", "type": "glvq", "inputs": {"features": "pca.features"},
     "params": {"model": ")" +
           kModel + R"("}}
  ]})";
  };
  EXPECT_EQ(kestrel::test::graph_error(graph(360, 0)), "");
  // 100 ccd values into a model of 360.
  EXPECT_THAT(kestrel::test::graph_error(graph(100, 0)),
              HasSubstr("/nodes/5/inputs/features: 'pca.features' takes vectors of 360 values, "
                        "but gets 100 from 'ccd.features' (g.json:6:5: /nodes/4)"));
  // 100 components into prototypes of 200.
  EXPECT_THAT(kestrel::test::graph_error(graph(360, 100)),
              HasSubstr("/nodes/6/inputs/features: 'glvq.features' takes vectors of 200 values, "
                        "but gets 100 from 'pca.features' (g.json:8:5: /nodes/5)"));
  EXPECT_THAT(kestrel::test::graph_error(graph(360, 300)),
              HasSubstr("/nodes/5/params: node 'pca' (type 'pca') failed to work out its ports' "
                        "caps: components 300 exceeds the 200 of model '" +
                        kModel + "'"));
}

// A field engineer's change of slice.high while frames flow: the mask follows from the next
// call of gray_slice on; a change that breaks the rule or a param that is not live changes
// nothing.
TEST(PluginContracts, GraySliceThresholdsChangeWhileTheGraphRuns) {
  auto p = kestrel::test::load(R"({"executor": {"kind": "sequential"}, "nodes": [
    {"id": "camera", "type": "test_pattern",
     "params": {"width": 176, "height": 144, "count": 10, "speed": 0}},
    {"id": "slice", "type": "gray_slice", "inputs": {"image": "camera.image"},
     "params": {"low": 0, "high": 90}}]})");
  std::map<std::uint64_t, int> lit;  // 255 pixels per frame
  p->tap("slice.mask", [&](const kestrel::Packet& pk) {
    lit[pk.header.seq] = cv::countNonZero(pk.as<kestrel::Image>()->mat);
  });
  p->tap("camera.image", [&](const kestrel::Packet& pk) {
    if (pk.header.seq == 5) p->set_param("slice", "high", 255);
  });
  auto refused = [&](const std::string& node, const std::string& param, int v) {
    try {
      p->set_param(node, param, v);
    } catch (const kestrel::ParamRefused& e) {
      return std::to_string(int(e.reason())) + " " + e.what();
    }
    return std::string("accepted");
  };
  const std::string bad = std::to_string(kestrel::ParamRefused::kBadValue) + " ";
  EXPECT_THAT(refused("slice", "low", 120), testing::StartsWith(bad + "node 'slice'"))
      << "(reason, then the message)";
  EXPECT_THAT(refused("slice", "low", 120), HasSubstr("breaks rule 'low <= high'"));
  EXPECT_THAT(refused("slice", "high", 256), testing::StartsWith(bad));
  EXPECT_THAT(refused("camera", "width", 64),
              testing::StartsWith(std::to_string(kestrel::ParamRefused::kNotLive) + " "));
  EXPECT_EQ(p->live_params()["slice"], (nlohmann::json{{"low", 0}, {"high", 90}}));

  kestrel::RunResult r = p->run();
  ASSERT_TRUE(r.ok) << r.error;
  ASSERT_EQ(r.param_changes.size(), 1u);
  EXPECT_EQ(r.param_changes[0].seq, 5u);
  // Pixel (x, y) of the still gradient is (x + y) mod 256.
  int dark = 0;
  for (int y = 0; y < 144; ++y) {
    for (int x = 0; x < 176; ++x) dark += (x + y) % 256 <= 90;
  }
  ASSERT_EQ(lit.size(), 10u);
  for (const auto& [seq, n] : lit) EXPECT_EQ(n, seq < 5 ? dark : 176 * 144) << "seq " << seq;
}

TEST(PluginContracts, LiveParamsAreWhatAFieldEngineerTunes) {
  std::set<std::string> live;
  for (const kestrel::NodeType* t : kestrel::test::registry()->types()) {
    if (t->plugin == "kestrel_testnodes") continue;
    for (const auto& p : t->spec.params()) {
      if (p.is_live) live.insert(t->name + "." + p.name);
    }
  }
  // The gains and speed limits of the controllers, the slice of the cap mission.
  EXPECT_EQ(live, (std::set<std::string>{
                      "gray_slice.low", "gray_slice.high", "velocity_p.gain", "velocity_p.kp",
                      "grid_check.early_exit", "collision_area.cruise_mps",
                      "collision_area.lateral_gain", "collision_area.max_lateral_mps",
                      "yaw_setpoint.gain", "yaw_setpoint.max_speed_mps",
                      "yaw_setpoint.max_yaw_rate_deg"}));
}

}  // namespace
