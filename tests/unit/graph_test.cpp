// Graph loading: every bad input names the file, the line, the JSON path and what was expected.
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>

#include "test_util.hpp"

using kestrel::test::graph_error;
using kestrel::test::parse;
using testing::HasSubstr;

namespace {

// A small valid graph; tests break one thing at a time.
const char* kChain = R"({
  "name": "chain",
  "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 5}},
    {"id": "p", "type": "test_pass", "inputs": {"image": "src.image"}},
    {"id": "x2", "type": "test_scale", "inputs": {"value": "src.value"}, "params": {"factor": 2}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "p.image"}}
  ]
})";

std::string replace(std::string s, const std::string& from, const std::string& to) {
  auto at = s.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  return s.replace(at, from.size(), to);
}

TEST(GraphLoad, ValidGraphHasNoProblems) {
  EXPECT_EQ(graph_error(kChain), "");
  auto g = parse(kChain);
  kestrel::validate(g, *kestrel::test::registry());
  EXPECT_EQ(g.name, "chain");
  ASSERT_EQ(g.nodes.size(), 4u);
  EXPECT_EQ(g.nodes[0].params["count"], 5);
  EXPECT_EQ(g.nodes[0].params["width"], 640);  // default filled in
  EXPECT_EQ(kestrel::topological_order(g), (std::vector<std::size_t>{0, 1, 2, 3}));
}

TEST(GraphLoad, MalformedJsonNamesLineAndColumn) {
  std::string bad = "{\n  \"nodes\": [\n    {\"id\": \"a\",, \"type\": \"x\"}\n  ]\n}\n";
  std::string e = graph_error(bad);
  EXPECT_THAT(e, HasSubstr("g.json:3:16: malformed JSON: syntax error"));
}

TEST(GraphLoad, UnknownNodeTypeSuggestsNearest) {
  std::string e = graph_error(replace(kChain, "\"test_pass\"", "\"test_pas\""));
  EXPECT_THAT(e, HasSubstr("g.json:5:25: /nodes/1/type: unknown node type 'test_pas' "
                           "(did you mean 'test_pass'?)"));
}

TEST(GraphLoad, UnknownInputPortSuggestsNearest) {
  std::string e =
      graph_error(replace(kChain, "{\"image\": \"src.image\"}", "{\"imgae\": \"src.image\"}"));
  EXPECT_THAT(e, HasSubstr("/nodes/1/inputs/imgae: node 'p' (type 'test_pass') has no input "
                           "'imgae' (did you mean 'image'?); inputs: image"));
}

TEST(GraphLoad, UnknownParamSuggestsNearest) {
  std::string e = graph_error(replace(kChain, "{\"count\": 5}", "{\"cuont\": 5}"));
  EXPECT_THAT(e, HasSubstr("g.json:4:63: /nodes/0/params/cuont: node 'src' (type 'test_counter') "
                           "has no param 'cuont' (did you mean 'count'?)"));
}

TEST(GraphLoad, ParamOfWrongTypeOrOutOfRange) {
  EXPECT_THAT(graph_error(replace(kChain, "{\"count\": 5}", "{\"count\": \"five\"}")),
              HasSubstr("/nodes/0/params/count: expected an integer in [0, 1000000000000], got "
                        "\"five\" (node 'src', type 'test_counter')"));
  EXPECT_THAT(graph_error(replace(kChain, "{\"factor\": 2}", "{\"factor\": 5000}")),
              HasSubstr("g.json:6:95: /nodes/2/params/factor: expected a number in [-1000, 1000], "
                        "got 5000"));
  EXPECT_THAT(graph_error(replace(kChain, "{\"factor\": 2}", "{\"mode\": \"ceil\"}")),
              HasSubstr("/nodes/2/params/mode: expected a string, one of \"round\", \"floor\", got "
                        "\"ceil\""));
}

TEST(GraphLoad, DuplicateNodeId) {
  std::string e = graph_error(replace(kChain, "\"id\": \"x2\"", "\"id\": \"p\""));
  EXPECT_THAT(e, HasSubstr("/nodes/2/id: duplicate node id 'p' (first defined at /nodes/1)"));
}

TEST(GraphLoad, InputWiredToMissingNodeOrPort) {
  EXPECT_THAT(graph_error(replace(kChain, "\"src.image\"", "\"srx.image\"")),
              HasSubstr("input 'image' of node 'p' is wired to 'srx.image', but there is no node "
                        "'srx' (did you mean 'src'?)"));
  EXPECT_THAT(graph_error(replace(kChain, "\"src.image\"", "\"src.imag\"")),
              HasSubstr("node 'src' (type 'test_counter') has no output 'imag' (did you mean "
                        "'image'?); outputs: image, value"));
}

TEST(GraphLoad, PortTypeMismatchNamesBothEnds) {
  std::string e = graph_error(replace(kChain, "\"src.image\"", "\"src.value\""));
  EXPECT_THAT(e, HasSubstr("g.json:5:58: /nodes/1/inputs/image: port type mismatch: 'src.value' "
                           "emits 'test.value' but 'p.image' takes 'image'"));
}

TEST(GraphLoad, RequiredInputLeftUnwired) {
  std::string e = graph_error(replace(kChain, ", \"inputs\": {\"image\": \"p.image\"}", ""));
  EXPECT_THAT(e, HasSubstr("g.json:7:5: /nodes/3: required input 'image' (image) of node 'out' "
                           "(type 'test_sink') is not wired"));
}

TEST(GraphLoad, CycleWithoutBackEdgeIsNamed) {
  const char* loop = R"({"nodes": [
    {"id": "src", "type": "test_counter"},
    {"id": "a", "type": "test_add", "inputs": {"a": "src.value", "b": "b.value"}},
    {"id": "b", "type": "test_scale", "inputs": {"value": "a.sum"}}
  ]})";
  EXPECT_THAT(graph_error(loop), HasSubstr("cycle without a back edge: a -> b -> a; mark one of "
                                           "its inputs \"back_edge\": true"));
  std::string ok =
      replace(loop, "\"b\": \"b.value\"", "\"b\": {\"from\": \"b.value\", \"back_edge\": true}");
  EXPECT_EQ(graph_error(ok), "");  // the back edge breaks the cycle
}

TEST(GraphLoad, ShapeErrors) {
  EXPECT_THAT(graph_error(R"({"nodes": [{"id": "src", "type": "test_counter", "parms": {}}]})"),
              HasSubstr("/nodes/0/parms: unknown node key 'parms' (did you mean 'params'?)"));
  EXPECT_THAT(
      graph_error(R"({"executor": {"kind": "parallel"}, "nodes": []})"),
      HasSubstr(
          "/executor/kind: expected \"sequential\", \"pipelined\" or \"pool\", got \"parallel\""));
  EXPECT_THAT(graph_error(R"({"executor": {"anticipate_us": -5}, "nodes": []})"),
              HasSubstr("/executor/anticipate_us: expected a number >= 0, got -5"));
  EXPECT_THAT(graph_error(R"({"executor": {"anticipate": 5}, "nodes": []})"),
              HasSubstr("did you mean 'anticipate_us'?"));
  EXPECT_THAT(graph_error(R"([1, 2])"), HasSubstr("a graph file holds an object, got an array"));
  EXPECT_THAT(graph_error(R"({"nodes": [{"id": "2x", "type": "test_counter"}]})"),
              HasSubstr("node id '2x' must match"));
  EXPECT_THAT(graph_error(R"({"nodes": [{"id": "s", "type": "test_counter"},
      {"id": "p", "type": "test_pass", "inputs": {"image": {"from": "s.image", "queue": 0}}}]})"),
              HasSubstr("/nodes/1/inputs/image/queue: expected an integer in [1, 1048576], got 0"));
}

// executor.cpus: a list of distinct cpu numbers; which the machine has is the run's to say.
TEST(GraphLoad, ExecutorCpusAreDistinctCpuNumbers) {
  const std::string expected =
      "expected a list of distinct cpu numbers from 0 to 1023 (as taskset -c numbers them), got ";
  for (const char* bad : {"[]", "[-1]", "[1.5]", "[1024]", "\"0-1\"", "3", "[\"0\"]"}) {
    EXPECT_THAT(graph_error(std::string(R"({"executor": {"cpus": )") + bad + R"(}, "nodes": []})"),
                HasSubstr(std::string("/executor/cpus: ") + expected + bad))
        << bad;
  }
  EXPECT_THAT(graph_error(R"({"executor": {"cpus": [2, 0, 2]}, "nodes": []})"),
              HasSubstr("/executor/cpus: cpu 2 is listed twice, in [2,0,2]"));
  auto g = parse(R"({"executor": {"cpus": [3, 0, 1]}, "nodes": [
      {"id": "src", "type": "test_counter"}]})");
  EXPECT_EQ(g.executor.cpus, (std::vector<int>{3, 0, 1}));
  kestrel::apply_sets(g, {"executor.cpus=[1000]"});
  EXPECT_EQ(g.executor.cpus, (std::vector<int>{1000}));  // not on this machine: the run says
  EXPECT_EQ(
      graph_error(R"({"nodes": [{"id": "src", "type": "test_counter"}]})", {"executor.cpus=[0,0]"}),
      "--set 'executor.cpus=[0,0]': cpu 0 is listed twice, in [0,0]");
}

TEST(GraphLoad, SetOverridesAndChecksParams) {
  auto g = parse(kChain);
  kestrel::apply_sets(g, {"src.count=9", "x2.mode=floor"});
  kestrel::validate(g, *kestrel::test::registry());
  EXPECT_EQ(g.nodes[0].params["count"], 9);
  EXPECT_EQ(g.nodes[2].params["mode"], "floor");  // a bare word is a string
  EXPECT_THAT(graph_error(kChain, {"src.count=-3"}),
              HasSubstr("/nodes/0/params/count: expected an integer in [0, 1000000000000], got -3 "
                        "(node 'src', type 'test_counter') (from --set src.count)"));
  EXPECT_THAT(graph_error(kChain, {"scr.count=3"}),
              HasSubstr("--set 'scr.count=3': no node 'scr' in g.json (did you mean 'src'?)"));
  EXPECT_THAT(graph_error(kChain, {"count=3"}), HasSubstr("expected node.param=value"));
}

TEST(GraphLoad, RelativePathParamsResolveAgainstGraphFolder) {
  auto g = parse(
      replace(kChain, "\"inputs\": {\"image\": \"p.image\"}",
              "\"inputs\": {\"image\": \"p.image\"}, \"params\": {\"log\": \"../out/seq.txt\"}"));
  kestrel::validate(g, *kestrel::test::registry());
  EXPECT_EQ(g.nodes[3].params["log"], std::string(KESTREL_SOURCE_DIR) + "/tests/out/seq.txt");
}

TEST(GraphLoad, EveryProblemIsReported) {
  std::string two = replace(replace(kChain, "\"test_pass\"", "\"nope\""), "{\"factor\": 2}",
                            "{\"factor\": true}");
  std::string e = graph_error(two);
  EXPECT_THAT(e, HasSubstr("unknown node type 'nope'"));
  EXPECT_THAT(e, HasSubstr("/nodes/2/params/factor: expected a number in [-1000, 1000], got true"));
}

TEST(GraphLoad, MissingFile) {
  try {
    kestrel::parse_graph_file("/nonexistent/graph.json");
    FAIL();
  } catch (const kestrel::GraphError& e) {
    EXPECT_EQ(std::string(e.what()),
              "/nonexistent/graph.json: cannot read graph file (no such file)");
  }
}

TEST(GraphLoad, DotShowsPortsAndBackEdges) {
  auto g = parse(R"({"name": "loop", "nodes": [
    {"id": "src", "type": "test_counter", "inputs": {"feedback": {"from": "x.value", "back_edge": true}}},
    {"id": "x", "type": "test_scale", "inputs": {"value": "src.value"}}]})");
  kestrel::validate(g, *kestrel::test::registry());
  std::string dot = kestrel::to_dot(g, *kestrel::test::registry());
  EXPECT_THAT(dot, HasSubstr("digraph \"loop\" {"));
  EXPECT_THAT(dot, HasSubstr("\"src\" -> \"x\" [label=\"value -> value (test.value)\"];"));
  EXPECT_THAT(dot, HasSubstr("\"x\" -> \"src\" [label=\"value -> feedback (test.value)\", "
                             "style=dashed, constraint=false];"));
}

}  // namespace

namespace {

// An input declared with Spec::input_any (jsonl's `in`) accepts every payload type, and the
// packet keeps the producer's type name.
TEST(GraphLoad, AnyTypeInputTakesEveryPayloadType) {
  auto dir = kestrel::test::scratch_dir("any_type");
  auto file = (dir / "log.jsonl").string();
  auto p = kestrel::test::load(R"({"name": "any", "executor": {"kind": "sequential"}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 3}},
    {"id": "log", "type": "jsonl", "inputs": {"in": "src.value"}, "params": {"file": ")" +
                               file + R"("}},
    {"id": "frames", "type": "jsonl", "inputs": {"in": "src.image"}}]})");
  ASSERT_TRUE(p->run().ok);
  std::ifstream in(file);
  std::vector<nlohmann::json> lines;
  for (std::string l; std::getline(in, l);) lines.push_back(nlohmann::json::parse(l));
  ASSERT_EQ(lines.size(), 3u);
  EXPECT_EQ(lines[2]["seq"], 2);
  EXPECT_EQ(lines[2]["type"], "test.value");
  EXPECT_TRUE(lines[2]["value"].is_null());  // a type jsonl does not know
}

}  // namespace

namespace {

using kestrel::test::run_command;

const std::string kRunner = KESTREL_RUNNER;
const std::string kGraphDir = std::string(KESTREL_SOURCE_DIR) + "/tests/graphs/";

std::string nested(std::size_t levels) {
  return std::string(levels, '[') + std::string(levels, ']');
}

// 100,000 levels crashed the recursive scanner; the scan is iterative and refuses depth 257.
TEST(GraphNesting, DeepNestingIsRefusedWhereItStarts) {
  // The root object is level 1, "nodes" level 2: its 256th '[' (byte 265) opens level 257.
  EXPECT_EQ(graph_error("{\"nodes\": " + nested(100000) + "}"),
            "g.json:1:266: nesting deeper than 256 levels");
  EXPECT_EQ(graph_error("{\"nodes\": " + std::string(100000, '[')),  // never closed
            "g.json:1:266: nesting deeper than 256 levels");
  // Inside a param, on line 3.
  std::string in_params =
      "{\"nodes\": [\n  {\"id\": \"src\", \"type\": \"test_counter\",\n"
      "   \"params\": {\"count\": " +
      nested(100000) + "}}]}";
  EXPECT_EQ(graph_error(in_params), "g.json:3:276: nesting deeper than 256 levels");
  // 256 levels are not refused for their depth.
  std::string e = graph_error("{\"nodes\": " + nested(255) + "}");
  EXPECT_THAT(e, HasSubstr("/nodes/0: expected a node object, got an array"));
  EXPECT_THAT(e, testing::Not(HasSubstr("nesting")));
}

TEST(GraphNesting, DeepSetValueIsRefused) {
  auto g = parse(kChain);
  try {
    kestrel::apply_sets(g, {"src.count=" + nested(100000)});
    FAIL() << "no throw";
  } catch (const kestrel::GraphError& e) {
    EXPECT_EQ(std::string(e.what()), "--set 'src.count=" + std::string(50, '[') +
                                         "...': the value nests deeper than 256 levels");
  }
}

TEST(GraphNesting, ValidateCommandRefusesDeepFile) {
  auto dir = kestrel::test::scratch_dir("deep");
  std::string file = (dir / "deep.json").string();
  std::ofstream(file) << "{\"nodes\": " << nested(100000) << "}\n";
  auto c = run_command(kRunner + " validate " + file);
  EXPECT_EQ(c.status, 2) << c.out;
  EXPECT_THAT(c.out, HasSubstr(file + ":1:266: nesting deeper than 256 levels"));
}

// Any text, however broken, is scanned to its end (the scan runs before the parser).
TEST(SourceMap, ScansAnyTextAndLocatesValues) {
  for (const char* t : {"", "{]", "[}", "{\"a\" 1 2 ]]]", "\"open", "{\"a\":", "\\", "{{{{", "]]]]",
                        "{\"a\": [1, {\"b\": }]}", ":::,,,", "{\"\\u12"}) {
    kestrel::SourceMap m(t);
    EXPECT_FALSE(m.too_deep()) << t;
  }
  kestrel::SourceMap m("{\"a\": [1,\n  {\"b~/\": true}], \"c\\u0064\": 2}");
  EXPECT_EQ(m.where("f", "/a/1/b~0~1"), "f:2:11");
  EXPECT_EQ(m.where("f", "/a/1"), "f:2:3");
  EXPECT_EQ(m.where("f", "/cd"), "f:2:30");    // the key's escape decoded
  EXPECT_EQ(m.where("f", "/a/7/x"), "f:1:7");  // the nearest located parent
  EXPECT_TRUE(m.duplicates().empty());
}

TEST(GraphTypes, WrongTypeIsReportedAtItsOwnPath) {
  EXPECT_THAT(graph_error(replace(kChain, "\"type\": \"test_pass\"", "\"type\": 42")),
              HasSubstr("g.json:5:25: /nodes/1/type: expected a string, got a number"));
  std::string e = graph_error(replace(kChain, "\"id\": \"src\"", "\"id\": true"));
  EXPECT_THAT(e, HasSubstr("g.json:4:12: /nodes/0/id: expected a string, got a boolean"));
  EXPECT_THAT(e, testing::Not(HasSubstr("a node needs")));
  EXPECT_THAT(graph_error(replace(kChain, "\"src.image\"}", "{\"from\": 7}}")),
              HasSubstr("/nodes/1/inputs/image/from: expected \"node.port\", got a number"));
  EXPECT_THAT(graph_error(R"({"nodes": {"id": "a"}})"),
              HasSubstr("g.json:1:11: /nodes: expected an array of node objects, got an object"));
  EXPECT_THAT(graph_error(R"({"description": 1, "nodes": [{"id": "a", "type": "test_counter",
                              "doc": ["x"]}]})"),
              testing::AllOf(HasSubstr("/description: expected a string, got a number"),
                             HasSubstr("/nodes/0/doc: expected a string, got an array")));
  // Missing is still reported at the node.
  EXPECT_THAT(graph_error(R"({"nodes": [{"id": "a"}]})"),
              HasSubstr("g.json:1:12: /nodes/0: a node needs \"type\""));
}

TEST(GraphDuplicates, RepeatedKeyNamesBothPlaces) {
  std::string twice = replace(kChain, "{\"count\": 5}", "{\"count\": 5,\n     \"count\": 6}");
  EXPECT_EQ(graph_error(twice),
            "g.json:5:6: /nodes/0/params/count: duplicate key 'count' (first at g.json:4:54); "
            "an object takes each key once");
  // Spelled with an escape, at the top level, in an input object: still the same key.
  std::string e = graph_error(R"({"nodes": [], "n\u006fdes": [
    {"id": "s", "type": "test_counter"},
    {"id": "p", "type": "test_pass", "inputs": {"image": {"from": "s.image", "from": "s.image"}}}]})");
  EXPECT_THAT(e, HasSubstr("g.json:1:15: /nodes: duplicate key 'nodes' (first at g.json:1:2)"));
  EXPECT_THAT(e, HasSubstr("g.json:3:78: /nodes/1/inputs/image/from: duplicate key 'from' "
                           "(first at g.json:3:59)"));
}

// gray_slice in a graph with a model file, a data folder and a video: what run refused before
// its first frame and validate passed.
std::string mission_graph(const std::string& slice_params, const std::string& model,
                          const std::string& folder) {
  return R"({"nodes": [
    {"id": "cam", "type": "test_pattern", "params": {"count": 2}},
    {"id": "gray", "type": "grayscale", "inputs": {"image": "cam.image"}},
    {"id": "slice", "type": "gray_slice", "inputs": {"image": "gray.image"}, "params": )" +
         slice_params + R"(},
    {"id": "data", "type": "image_folder", "params": {"dir": ")" +
         folder + R"("}},
    {"id": "pca", "type": "pca", "inputs": {"features": "cam.image"}, "params": {"model": ")" +
         model + R"("}}
  ]})";
}

// A node whose configure refuses what no declared rule says: morphology's kernel side must be
// odd.
const char* const kEvenKernel = R"({"nodes": [
    {"id": "cam", "type": "test_pattern", "params": {"count": 2}},
    {"id": "open", "type": "morphology", "inputs": {"image": "cam.image"}, "params": {"size": 4}}
  ]})";

TEST(GraphValidate, ConfigureChecksRunAtValidate) {
  std::string e = graph_error(kEvenKernel);
  EXPECT_THAT(e, HasSubstr("g.json:3:86: /nodes/1/params: node 'open' (type 'morphology') failed "
                           "to configure: size (4) must be odd"));
  // A declared rule between params is checked before configure, at the param the file sets.
  e = graph_error(
      mission_graph(R"({"low": 200, "high": 100})", "../../graphs/models/cap_glvq.json", "."));
  EXPECT_THAT(e, HasSubstr("/nodes/2/params/low: node 'slice' (type 'gray_slice') breaks rule "
                           "'low <= high': low is 200, high is 100"));
}

TEST(GraphValidate, PathParamsThatANodeReadsMustExist) {
  const std::string tests = std::string(KESTREL_SOURCE_DIR) + "/tests";
  std::string e = graph_error(mission_graph("{}", "models/none.json", "../nope"));
  EXPECT_THAT(e, HasSubstr("/nodes/3/params/dir: '" + tests +
                           "/nope' is not a folder: it does not exist (node 'data', type "
                           "'image_folder')"));
  EXPECT_THAT(e, HasSubstr("/nodes/4/params/model: '" + tests +
                           "/graphs/models/none.json' is not a file: it does not exist (node "
                           "'pca', type 'pca')"));
  e = graph_error(mission_graph("{}", "invalid", "chain.json"));
  EXPECT_THAT(e, HasSubstr("'" + tests + "/graphs/chain.json' is not a folder: it is a file"));
  EXPECT_THAT(e, HasSubstr("'" + tests + "/graphs/invalid' is not a file: it is a folder"));
}

TEST(GraphValidate, RequiredParamsMustBeSet) {
  std::string e = graph_error(R"({"nodes": [
    {"id": "cam", "type": "test_pattern"},
    {"id": "save", "type": "image_writer", "inputs": {"image": "cam.image"}},
    {"id": "data", "type": "image_folder", "params": {"dir": ""}}]})");
  EXPECT_THAT(e, HasSubstr("g.json:3:5: /nodes/1/params: node 'save' (type 'image_writer') needs "
                           "param 'dir' (a path string: output folder (created)); it has no "
                           "default"));
  EXPECT_THAT(e, HasSubstr("/nodes/2/params/dir: expected a path, got \"\" (the param is "
                           "required) (node 'data', type 'image_folder')"));
  // The harness checks the same.
  try {
    kestrel::resolve_params(kestrel::test::registry()->find("glvq")->spec, nlohmann::json::object(),
                            "g", ".");
    FAIL() << "no throw";
  } catch (const kestrel::GraphError& e) {
    EXPECT_EQ(std::string(e.what()),
              "node 'g': needs param 'model' (a path to an existing file: model file); it has "
              "no default");
  }
}

TEST(GraphValidate, EveryInputLatestIsRefusedAtValidate) {
  std::string e = graph_error(R"({"nodes": [
    {"id": "src", "type": "test_counter"},
    {"id": "a", "type": "test_add", "inputs": {"a": {"from": "src.value", "sync": "latest"},
                                               "b": {"from": "src.value", "sync": "latest"}}}]})");
  EXPECT_THAT(e, HasSubstr("g.json:3:47: /nodes/1/inputs: every wired input of node 'a' is sync "
                           "latest, so nothing would trigger it; match at least one"));
}

// Configure failures of Pipeline::load are the graph's problems too (exit status 2).
TEST(GraphValidate, PipelineConfiguresEachNodeOnce) {
  try {
    kestrel::test::load(kEvenKernel);
    FAIL() << "no throw";
  } catch (const kestrel::GraphError& e) {
    EXPECT_EQ(e.code(), kestrel::ErrorCode::kGraph);
    EXPECT_THAT(std::string(e.what()),
                HasSubstr("/nodes/1/params: node 'open' (type 'morphology') failed to "
                          "configure: size (4) must be odd"));
  }
  auto p = kestrel::test::load(kChain);
  EXPECT_TRUE(p->run().ok);
}

TEST(GraphSet, NodeKeysAndExecutorKeys) {
  auto g = parse(kChain);
  kestrel::apply_sets(
      g, {"src.max_fps=10", "p.on_error=skip", "executor.max_fps=25", "executor.kind=pipelined",
          "executor.on_error=skip", "executor.spin_us=0"});
  EXPECT_EQ(g.nodes[0].max_fps, 10.0);
  EXPECT_EQ(g.nodes[1].on_error, kestrel::OnError::kSkip);
  EXPECT_EQ(g.nodes[0].params.count("max_fps"), 0u);  // a node key, not a param
  EXPECT_EQ(g.executor.max_fps, 25.0);
  EXPECT_EQ(g.executor.kind, "pipelined");
  EXPECT_EQ(g.executor.on_error, kestrel::OnError::kSkip);
  EXPECT_EQ(g.executor.spin_us, 0.0);
  kestrel::validate(g, *kestrel::test::registry());

  EXPECT_EQ(graph_error(kChain, {"executor.maxfps=1"}),
            "--set 'executor.maxfps=1': no executor key 'maxfps' (did you mean 'max_fps'?); "
            "executor keys: kind, max_fps, on_error, spin_us, anticipate_us, threads, cpus");
  EXPECT_EQ(
      graph_error(kChain, {"executor.kind=parallel"}),
      "--set 'executor.kind=parallel': expected \"sequential\", \"pipelined\" or \"pool\", got "
      "\"parallel\"");
  EXPECT_EQ(graph_error(kChain, {"src.max_fps=-1"}),
            "--set 'src.max_fps=-1': expected a number > 0, got -1");
  EXPECT_EQ(graph_error(kChain, {"src.on_error=ignore"}),
            "--set 'src.on_error=ignore': expected \"stop\" or \"skip\", got \"ignore\"");
  EXPECT_THAT(graph_error(kChain, {"p.max_fps=5"}),
              HasSubstr("g.json:5:5: /nodes/1/max_fps: max_fps paces sources only, and node 'p' "
                        "has wired inputs; set it on its source (from --set p.max_fps)"));
}

TEST(GraphSet, NodeIdExecutorIsReserved) {
  EXPECT_THAT(graph_error(replace(kChain, "\"id\": \"x2\"", "\"id\": \"executor\"")),
              HasSubstr("g.json:6:12: /nodes/2/id: node id 'executor' is reserved: --set "
                        "executor.KEY sets the graph's executor; rename the node"));
}

TEST(GraphCli, SetExecutorAndNodeKeysFromTheCommandLine) {
  auto c = run_command(kRunner + " run " + kGraphDir +
                       "chain.json --log-level warn --set executor.kind=pipelined --set "
                       "src.max_fps=1000 --set executor.max_fps=2000");
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_THAT(c.out, HasSubstr("executor pipelined"));
  EXPECT_THAT(c.out, HasSubstr("(target 1000)"));  // the node's max_fps wins over the executor's
}

TEST(GraphCli, ConfigureFailureExitsTwoForRunAndValidate) {
  auto dir = kestrel::test::scratch_dir("configure_cli");
  std::string file = (dir / "slice.json").string();
  std::ofstream(file) << kEvenKernel;
  for (const char* verb : {"run", "validate"}) {
    auto c = run_command(kRunner + " " + verb + " " + file);
    EXPECT_EQ(c.status, 2) << verb << "\n" << c.out;
    EXPECT_THAT(c.out, HasSubstr(file + ":3:86: /nodes/1/params: node 'open' (type 'morphology') "
                                        "failed to configure: size (4) must be odd"))
        << verb;
  }
}

TEST(GraphCli, PluginsPrintIntegerRangesAsIntegers) {
  auto c = run_command(kRunner + " plugins gray_slice image_folder glvq");
  EXPECT_EQ(c.status, 0);
  EXPECT_TRUE(std::regex_search(c.out, std::regex(R"(param low +integer = 0 in \[0, 255\] )")))
      << c.out;
  EXPECT_TRUE(std::regex_search(
      c.out, std::regex(R"(param seed +integer = 1 in \[0, 1000000000000000\] )")));
  EXPECT_TRUE(std::regex_search(
      c.out, std::regex(R"(param model +path required \(an existing file\)  model file)")));
  auto plugins = kestrel::describe_plugins(*kestrel::test::registry());
  for (const auto& t : plugins) {
    if (t["name"] != "gray_slice") continue;
    EXPECT_TRUE(t["params"][0]["max"].is_number_integer());
    EXPECT_EQ(t["params"][0]["max"].dump(), "255");
  }
  auto schema = kestrel::graph_schema(*kestrel::test::registry());
  const auto& low = schema["definitions"]["params.gray_slice"]["properties"]["low"];
  EXPECT_EQ(low["maximum"].dump(), "255");
  const auto& glvq = schema["definitions"]["params.glvq"];
  EXPECT_EQ(glvq["required"], nlohmann::json({"model"}));
  EXPECT_FALSE(glvq["properties"]["model"].contains("default"));
}

}  // namespace

namespace {

// A bgr8 source, two pass-throughs, and a sink that declares what it takes.
std::string caps_chain(const std::string& sink_params) {
  return R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"width": 8, "height": 6}},
    {"id": "p1", "type": "test_pass", "inputs": {"image": "src.image"}},
    {"id": "p2", "type": "test_pass", "inputs": {"image": "p1.image"}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "p2.image"}, "params": )" +
         sink_params + R"(}
  ]})";
}

}  // namespace

TEST(GraphCaps, AnEncodingMismatchTwoNodesApartNamesBothEnds) {
  std::string e = graph_error(caps_chain(R"({"encodings": ["mono8"]})"));
  EXPECT_THAT(e, HasSubstr("g.json:5:60: /nodes/3/inputs/image: 'out.image' takes mono8, but "
                           "gets bgr8 from 'src.image' (g.json:2:5: /nodes/0), passed on by "
                           "'p1' and 'p2'"));
  EXPECT_EQ(graph_error(caps_chain(R"({"encodings": ["mono8", "bgr8"]})")), "");
  EXPECT_EQ(graph_error(caps_chain(R"({})")), "");
}

TEST(GraphCaps, SizesFromParamsAreChecked) {
  std::string e = graph_error(caps_chain(R"({"width": 4, "height": 4})"));
  EXPECT_THAT(e, HasSubstr("/nodes/3/inputs/image: 'out.image' takes 4x4 images, but gets 8x6 "
                           "from 'src.image' (g.json:2:5: /nodes/0), passed on by 'p1' and "
                           "'p2'"));
  EXPECT_EQ(graph_error(caps_chain(R"({"width": 8, "height": 6})")), "");
  // Both at once: one message with both reasons.
  e = graph_error(caps_chain(R"({"width": 4, "height": 4, "encodings": ["rgb8"]})"));
  EXPECT_THAT(e, HasSubstr("takes rgb8, but gets bgr8 from 'src.image' (g.json:2:5: /nodes/0), "
                           "passed on by 'p1' and 'p2'; 'out.image' takes 4x4 images"));
}

TEST(GraphCaps, AFailingCapsFunctionIsTheNodesProblem) {
  std::string e = graph_error(caps_chain(R"({"encodings": "mono8"})"));
  EXPECT_THAT(e, HasSubstr("/nodes/3/params: node 'out' (type 'test_sink') failed to work out "
                           "its ports' caps: "));
}

TEST(GraphRules, ABrokenRuleNamesTheRuleAndTheValues) {
  std::string e = graph_error(
      replace(kChain, "\"params\": {\"factor\": 2}", "\"params\": {\"min\": 5, \"max\": 1}"));
  EXPECT_THAT(e, HasSubstr("/nodes/2/params/min: node 'x2' (type 'test_scale') breaks rule "
                           "'min <= max': min is 5, max is 1"));
  // A param left at its default counts too; the path is that of the one the file sets.
  e = graph_error(replace(kChain, "\"params\": {\"factor\": 2}", "\"params\": {\"max\": -2000000000000}"));
  EXPECT_THAT(e, HasSubstr("/nodes/2/params/max: node 'x2' (type 'test_scale') breaks rule "
                           "'min <= max': min is -1000000000000, max is -2000000000000"));
  EXPECT_EQ(graph_error(replace(kChain, "\"params\": {\"factor\": 2}",
                                "\"params\": {\"min\": 1, \"max\": 1}")),
            "");
}

