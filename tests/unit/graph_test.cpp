// Graph loading: every bad input names the file, the line, the JSON path and what was expected.
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>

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
      HasSubstr("/executor/kind: expected \"sequential\" or \"pipelined\", got \"parallel\""));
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
