// The `kestrel` runner end to end: exit codes, messages, summary, signals, schema.
#include <gtest/gtest.h>

#include <fstream>
#include <nlohmann/json.hpp>
#include <regex>

#include "test_util.hpp"

using kestrel::test::run_command;
using testing::HasSubstr;

namespace {

const std::string kRunner = KESTREL_RUNNER;
const std::string kGraphs = std::string(KESTREL_SOURCE_DIR) + "/tests/graphs/";

kestrel::test::Command kestrel_cmd(const std::string& args) {
  return run_command(kRunner + " " + args);
}

TEST(Cli, ValidateAcceptsGoodGraphs) {
  auto c = kestrel_cmd("validate " + kGraphs + "chain.json " + kGraphs + "loop.json " + kGraphs +
                       "endless.json " + kGraphs + "throwing.json");
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_THAT(c.out, HasSubstr("chain.json: ok (4 nodes)"));
  EXPECT_THAT(c.out, HasSubstr("loop.json: ok (3 nodes)"));
}

struct BadGraph {
  const char* file;
  const char* message;
};

TEST(Cli, ValidateRejectsBadGraphsWithWhereAndWhat) {
  const BadGraph cases[] = {
      {"malformed.json",
       "invalid/malformed.json:3:23: malformed JSON: syntax error while parsing object"},
      {"unknown_type.json",
       "invalid/unknown_type.json:3:27: /nodes/0/type: unknown node type 'test_countr' (did you "
       "mean 'test_counter'?)"},
      {"bad_param.json",
       "invalid/bad_param.json:3:63: /nodes/0/params/width: expected an integer in [1, 8192], got "
       "0 (node 'src', type 'test_counter')"},
      {"cycle.json", "cycle without a back edge: a -> b -> a"},
      {"type_mismatch.json",
       "/nodes/1/inputs/image: port type mismatch: 'src.value' emits 'test.value' but 'p.image' "
       "takes 'image'"},
      {"unknown_key.json",
       "/nodes/0/parameters: unknown node key 'parameters' (did you mean 'params'?)"},
  };
  for (const auto& bad : cases) {
    auto c = kestrel_cmd("validate " + kGraphs + "invalid/" + bad.file);
    EXPECT_EQ(c.status, 2) << bad.file << "\n" << c.out;
    EXPECT_THAT(c.out, HasSubstr(bad.message)) << bad.file;
  }
}

TEST(Cli, RunPrintsSummaryAndHonoursSet) {
  auto c = kestrel_cmd("run " + kGraphs + "chain.json --set src.count=7 --log-level warn");
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_TRUE(std::regex_search(c.out, std::regex(R"(\nout\s+test_sink\s+7\s+0\s+0\s+0\s)")))
      << c.out;
  EXPECT_TRUE(std::regex_search(c.out, std::regex(R"(\nsrc\s+test_counter\s+8\s+7\s)"))) << c.out;
  EXPECT_THAT(c.out, HasSubstr("executor sequential"));
}

TEST(Cli, RunWithOtherExecutorAndFrameLimit) {
  auto c = kestrel_cmd("run " + kGraphs +
                       "endless.json --executor sequential --frames 25 --set src.width=8");
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_TRUE(std::regex_search(c.out, std::regex(R"(\nout\s+test_sink\s+25\s)"))) << c.out;
}

TEST(Cli, FailingNodeExitsOneNamingIt) {
  auto c = kestrel_cmd("run " + kGraphs + "throwing.json");
  EXPECT_EQ(c.status, 1) << c.out;
  EXPECT_THAT(c.out, HasSubstr("kestrel: run failed: node 'boom' (type 'test_throw') failed in "
                               "process at seq 2: lens cap on"));
  auto skip =
      kestrel_cmd("run " + kGraphs + "throwing.json --log-level error --set boom.every=1000");
  EXPECT_EQ(skip.status, 0) << skip.out;
}

TEST(Cli, SigintStopsCleanlyAndStillReports) {
  auto c = run_command("sh -c '" + kRunner + " run " + kGraphs +
                       "endless.json & pid=$!; sleep 1; kill -INT $pid; wait $pid; echo exit=$?'");
  EXPECT_THAT(c.out, HasSubstr("exit=0"));
  EXPECT_THAT(c.out, HasSubstr("stopping sources and draining"));
  EXPECT_THAT(c.out, HasSubstr("stopped by signal"));
  std::smatch m;
  ASSERT_TRUE(std::regex_search(c.out, m, std::regex(R"(\nsrc\s+test_counter\s+(\d+)\s+(\d+)\s)")))
      << c.out;
  ASSERT_TRUE(std::regex_search(c.out, m, std::regex(R"(\nout\s+test_sink\s+(\d+)\s)"))) << c.out;
  EXPECT_GT(std::stoul(m[1]), 100u);  // about 1000 in a second at max_fps 1000
}

TEST(Cli, UsageErrorsExitTwo) {
  EXPECT_EQ(kestrel_cmd("").status, 2);
  auto c = kestrel_cmd("frobnicate");
  EXPECT_EQ(c.status, 2);
  EXPECT_THAT(c.out, HasSubstr("kestrel: unknown command 'frobnicate'"));
  c = kestrel_cmd("run " + kGraphs + "chain.json --fast");
  EXPECT_EQ(c.status, 2);
  EXPECT_THAT(c.out, HasSubstr("unknown option '--fast'"));
  c = kestrel_cmd("run " + kGraphs + "chain.json --frames ten");
  EXPECT_THAT(c.out, HasSubstr("--frames expects a non-negative integer, got 'ten'"));
  c = kestrel_cmd("run " + kGraphs + "chain.json --plugin-path /nonexistent/dir");
  EXPECT_EQ(c.status, 2);
  EXPECT_THAT(c.out,
              HasSubstr("plugin directory '/nonexistent/dir' (from --plugin-path) does not exist"));
  c = kestrel_cmd("run /nonexistent/g.json");
  EXPECT_EQ(c.status, 2);
  EXPECT_THAT(c.out, HasSubstr("/nonexistent/g.json: cannot read graph file (no such file)"));
}

TEST(Cli, HelpOnEveryVerb) {
  for (const char* verb : {"run", "validate", "plugins", "schema", "dot"}) {
    auto c = kestrel_cmd(std::string(verb) + " --help");
    EXPECT_EQ(c.status, 0) << verb;
    EXPECT_THAT(c.out, HasSubstr(std::string("usage: kestrel ") + verb)) << verb;
  }
  auto c = kestrel_cmd("help");
  EXPECT_EQ(c.status, 0);
  EXPECT_THAT(c.out, HasSubstr("Exit status: 0 ok, 1 the run failed"));
}

TEST(Cli, DotDrawsTheWiredGraph) {
  auto c = kestrel_cmd("dot " + kGraphs + "loop.json");
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_THAT(c.out, HasSubstr("\"src\" -> \"inc\" [label=\"value -> value (test.value)\"];"));
  EXPECT_THAT(
      c.out,
      HasSubstr("\"inc\" -> \"src\" [label=\"value -> feedback (test.value)\", style=dashed"));
}

TEST(Cli, PluginsListsContracts) {
  auto c = kestrel_cmd("plugins --json");
  ASSERT_EQ(c.status, 0) << c.out;
  auto all = nlohmann::json::parse(c.out);
  auto it = std::find_if(all.begin(), all.end(), [](auto& t) { return t["name"] == "test_scale"; });
  ASSERT_NE(it, all.end());
  EXPECT_EQ((*it)["plugin"], "kestrel_testnodes");
  EXPECT_EQ((*it)["inputs"][0]["type"], "test.value");
  EXPECT_EQ((*it)["params"][0]["name"], "factor");
  EXPECT_EQ((*it)["params"][0]["type"], "number");
  EXPECT_EQ((*it)["params"][0]["max"], 1000);
  EXPECT_EQ((*it)["params"][2]["choices"], nlohmann::json({"round", "floor"}));
  auto text = kestrel_cmd("plugins");
  EXPECT_THAT(text.out,
              HasSubstr("param factor       number = 1.0 in [-1000.0, 1000.0]  multiplier"));
}

TEST(Cli, CommittedSchemaIsWhatTheRunnerGenerates) {
  auto c = kestrel_cmd("schema");
  ASSERT_EQ(c.status, 0) << c.out;
  std::ifstream in(std::string(KESTREL_SOURCE_DIR) + "/schemas/graph.schema.json");
  ASSERT_TRUE(in) << "schemas/graph.schema.json is missing";
  std::string committed((std::istreambuf_iterator<char>(in)), {});
  EXPECT_EQ(nlohmann::json::parse(c.out), nlohmann::json::parse(committed))
      << "regenerate it: build/bin/kestrel schema > schemas/graph.schema.json";
}

}  // namespace
