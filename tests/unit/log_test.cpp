// Node logs: the prefix, per-node levels against the runner's, the log_level node key, the
// --log-level NODE=LEVEL flag and levels changed while a graph runs.
#include <gtest/gtest.h>

#include <fstream>
#include <kestrel/log.hpp>
#include <kestrel/params.hpp>
#include <sstream>
#include <thread>

#include "log_capture.hpp"
#include "test_util.hpp"

using kestrel::LogLevel;
using kestrel::NodeLog;
using kestrel::test::LogCapture;
using testing::ElementsAre;
using testing::HasSubstr;
using testing::Not;

namespace {

const std::string kRunner = KESTREL_RUNNER;

// No stats samples: the monitor's lines stay out of the captured log.
kestrel::RunOptions no_samples(std::optional<std::string> executor = std::nullopt) {
  kestrel::RunOptions o;
  o.executor = std::move(executor);
  o.stats_interval_s = 0;
  return o;
}

// A counter feeding two test_log nodes, `a` and `b`, with the node keys given.
std::string two_loggers(const std::string& a_keys, const std::string& b_keys, int frames = 2) {
  return R"({"executor": {"kind": "sequential"}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": )" +
         std::to_string(frames) + R"(, "width": 4, "height": 4}},
    {"id": "a", "type": "test_log", "inputs": {"image": "src.image"})" +
         a_keys + R"(},
    {"id": "b", "type": "test_log", "inputs": {"image": "src.image"})" +
         b_keys + "}]}";
}

TEST(NodeLog, EveryLineStartsWithTheNodeIdAndType) {
  LogCapture cap(spdlog::level::trace);
  NodeLog log("camera", "video", LogLevel::kTrace);
  log.info("opened 'clip.mp4'");
  log.trace("frame 0");
  NodeLog untyped("raw", "", LogLevel::kInfo);
  untyped.warn("no type known");
  EXPECT_THAT(cap.lines(), ElementsAre("[info] node 'camera' (video): opened 'clip.mp4'",
                                       "[trace] node 'camera' (video): frame 0",
                                       "[warning] node 'raw': no type known"));
  EXPECT_EQ(log.prefix(), "node 'camera' (video): ");
}

TEST(NodeLog, LevelsOrderTraceToOffAndOffShowsNothing) {
  LogCapture cap(spdlog::level::trace);
  NodeLog log("n", "t", LogLevel::kWarn);
  EXPECT_FALSE(log.enabled(LogLevel::kInfo));
  EXPECT_TRUE(log.enabled(LogLevel::kWarn));
  EXPECT_TRUE(log.enabled(LogLevel::kError));
  log.set_level(LogLevel::kOff);
  EXPECT_EQ(log.level(), LogLevel::kOff);
  EXPECT_FALSE(log.enabled(LogLevel::kError));
  EXPECT_FALSE(log.enabled(LogLevel::kOff));
  log.error("never shown");
  log.set_level(LogLevel::kTrace);
  EXPECT_TRUE(log.enabled(LogLevel::kTrace));
  EXPECT_FALSE(log.enabled(LogLevel::kOff));  // kOff is no level a line is written at
  log.log(LogLevel::kOff, "never shown either");
  EXPECT_EQ(cap.text(), "");
}

TEST(NodeLog, WithoutALevelItTakesTheRunnersWhenMade) {
  LogCapture cap(spdlog::level::warn);
  EXPECT_EQ(kestrel::global_log_level(), LogLevel::kWarn);
  NodeLog log("n", "t");
  EXPECT_EQ(log.level(), LogLevel::kWarn);
  kestrel::Params p("n", nlohmann::json::object());
  EXPECT_EQ(p.log().level(), LogLevel::kWarn);
  EXPECT_EQ(p.log().node_id(), "n");
}

TEST(NodeLog, LevelNamesRoundTrip) {
  for (const auto& name : kestrel::log_level_names()) {
    auto level = kestrel::parse_log_level(name);
    ASSERT_TRUE(level) << name;
    EXPECT_EQ(kestrel::log_level_name(*level), name);
  }
  EXPECT_EQ(kestrel::parse_log_level("warning"), std::nullopt);
  EXPECT_EQ(kestrel::parse_log_level("DEBUG"), std::nullopt);
  EXPECT_EQ(kestrel::log_level_names().size(), 6u);
}

// --log-level info --log-level a=debug: a's debug lines, configure's included, and no one
// else's, not core's own spdlog::debug nor kestrel::log's.
TEST(NodeLog, ANodeFinerThanTheRunnerShowsItsLinesAndNoOneElses) {
  LogCapture cap(spdlog::level::info);
  auto p = kestrel::test::load(two_loggers(R"(, "log_level": "debug")", ""));
  kestrel::RunResult r = p->run(no_samples());
  ASSERT_TRUE(r.ok) << r.error;
  spdlog::debug("core debug line");
  kestrel::log(LogLevel::kDebug, "free debug line");
  EXPECT_THAT(cap.of("[debug] node 'a' (test_log): "),
              ElementsAre("configure", "debug seq 0", "debug seq 1"));
  EXPECT_THAT(cap.of("[info] node 'a' (test_log): "),
              ElementsAre("start", "info seq 0", "info seq 1", "stop"));
  EXPECT_THAT(cap.of("[info] node 'b' (test_log): "),
              ElementsAre("start", "info seq 0", "info seq 1", "stop"));
  EXPECT_THAT(cap.text(), Not(HasSubstr("[trace]")));
  for (const auto& l : cap.lines()) {
    if (l.rfind("[debug]", 0) == 0) {
      EXPECT_THAT(l, HasSubstr("node 'a' (test_log): "));
    }
  }
}

// --log-level debug --log-level b=warn: b shows warnings and errors only; a follows the runner.
TEST(NodeLog, ANodeCoarserThanTheRunnerHidesItsLowerLines) {
  LogCapture cap(spdlog::level::debug);
  auto p = kestrel::test::load(two_loggers("", R"(, "log_level": "warn")", 1));
  ASSERT_TRUE(p->run(no_samples()).ok);
  EXPECT_THAT(cap.of("[debug] node 'a' (test_log): "), ElementsAre("configure", "debug seq 0"));
  std::vector<std::string> b;
  for (const auto& l : cap.lines()) {
    if (l.find("node 'b' (test_log): ") != std::string::npos) b.push_back(l);
  }
  EXPECT_THAT(b, ElementsAre("[warning] node 'b' (test_log): warn seq 0",
                             "[error] node 'b' (test_log): error seq 0"));
  spdlog::debug("core debug line");
  EXPECT_THAT(cap.text(), HasSubstr("[debug] core debug line"));
}

TEST(NodeLog, OffSilencesANodeEvenItsErrors) {
  LogCapture cap(spdlog::level::trace);
  auto p = kestrel::test::load(two_loggers("", R"(, "log_level": "off")", 1));
  ASSERT_TRUE(p->run(no_samples()).ok);
  EXPECT_THAT(cap.text(), Not(HasSubstr("node 'b'")));
  EXPECT_THAT(cap.of("[trace] node 'a' (test_log): "), ElementsAre("trace seq 0"));
  EXPECT_THAT(cap.of("[error] node 'a' (test_log): "), ElementsAre("error seq 0"));
}

TEST(NodeLog, SetOverridesTheGraphsLevel) {
  LogCapture cap(spdlog::level::info);
  auto g = kestrel::test::parse(two_loggers(R"(, "log_level": "error")", ""));
  kestrel::apply_sets(g, {"a.log_level=debug", "b.log_level=\"off\""});
  EXPECT_EQ(g.nodes[1].log_level, LogLevel::kDebug);
  EXPECT_EQ(g.nodes[2].log_level, LogLevel::kOff);
  EXPECT_EQ(g.nodes[0].log_level, std::nullopt);
  EXPECT_EQ(g.nodes[1].overridden.count("log_level"), 1u);
  EXPECT_TRUE(g.nodes[1].params.empty());  // a node key, not a param
  auto p = kestrel::Pipeline::from_decl(std::move(g), kestrel::test::registry());
  ASSERT_TRUE(p->run(no_samples()).ok);
  EXPECT_THAT(cap.of("[debug] node 'a' (test_log): "),
              ElementsAre("configure", "debug seq 0", "debug seq 1"));
  EXPECT_THAT(cap.text(), Not(HasSubstr("node 'b'")));
}

TEST(NodeLog, BadLevelsInTheGraphNameTheirPlaceAndTheAcceptedValues) {
  std::string g = R"({"nodes": [
  {"id": "src", "type": "test_counter"},
  {"id": "log", "type": "test_log", "inputs": {"image": "src.image"}, "log_level": "debg"}]})";
  EXPECT_THAT(kestrel::test::graph_error(g),
              HasSubstr("g.json:3:84: /nodes/1/log_level: expected a log level, one of \"trace\", "
                        "\"debug\", \"info\", \"warn\", \"error\", \"off\", got \"debg\" (did you "
                        "mean 'debug'?)"));
  std::string number = R"({"nodes": [{"id": "src", "type": "test_counter", "log_level": 2}]})";
  EXPECT_THAT(kestrel::test::graph_error(number),
              HasSubstr("g.json:1:63: /nodes/0/log_level: expected a log level, one of \"trace\", "
                        "\"debug\", \"info\", \"warn\", \"error\", \"off\", got 2"));
  std::string far = R"({"nodes": [{"id": "src", "type": "test_counter", "log_level": "loud"}]})";
  EXPECT_THAT(kestrel::test::graph_error(far), HasSubstr("got \"loud\""));
  EXPECT_THAT(kestrel::test::graph_error(far), Not(HasSubstr("did you mean")));
  std::string typo = R"({"nodes": [{"id": "src", "type": "test_counter", "log_levl": "info"}]})";
  EXPECT_THAT(kestrel::test::graph_error(typo),
              HasSubstr("/nodes/0/log_levl: unknown node key 'log_levl' (did you mean "
                        "'log_level'?)"));
  EXPECT_THAT(kestrel::test::graph_error(R"({"nodes": [{"id": "src", "type": "test_counter"}]})",
                                         {"src.log_level=verbose"}),
              HasSubstr("--set 'src.log_level=verbose': expected a log level, one of \"trace\", "
                        "\"debug\", \"info\", \"warn\", \"error\", \"off\", got \"verbose\""));
}

TEST(NodeLog, SetLogLevelNamesAnUnknownNode) {
  auto p = kestrel::test::load(two_loggers("", ""));
  try {
    p->set_log_level("aa", LogLevel::kDebug);
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_EQ(e.code(), kestrel::ErrorCode::kUsage);
    EXPECT_THAT(e.what(), HasSubstr("no node 'aa' in the graph (did you mean 'a'?)"));
  }
}

// A tap on a's output runs on the executor's thread after a's call for that seq: the level
// it sets (from another thread, as an HTTP handler would) holds from a's next call on.
TEST(NodeLog, SetLogLevelWhileTheGraphRunsTakesEffectAtTheNextLine) {
  LogCapture cap(spdlog::level::info);
  auto p = kestrel::test::load(two_loggers("", "", 6));
  p->tap("a.image", [&](const kestrel::Packet& pk) {
    if (pk.header.seq == 2) std::thread([&] { p->set_log_level("a", LogLevel::kDebug); }).join();
    if (pk.header.seq == 4) std::thread([&] { p->set_log_level("a", LogLevel::kError); }).join();
  });
  kestrel::RunResult r = p->run(no_samples("sequential"));
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_THAT(cap.of("[debug] node 'a' (test_log): "), ElementsAre("debug seq 3", "debug seq 4"));
  EXPECT_THAT(cap.of("[info] node 'a' (test_log): "),
              ElementsAre("start", "info seq 0", "info seq 1", "info seq 2", "info seq 3",
                          "info seq 4"));  // from seq 5 on only errors, and no "stop"
  EXPECT_EQ(cap.of("[error] node 'a' (test_log): ").size(), 6u);
  EXPECT_THAT(cap.of("[debug] node 'b' (test_log): "), ElementsAre());
}

TEST(NodeLog, RunnerLogLevelNodeFlagSetsOneNodesLevel) {
  auto dir = kestrel::test::scratch_dir("node_log_cli");
  std::ofstream(dir / "g.json") << two_loggers("", "", 1);
  auto c = kestrel::test::run_command(kRunner + " run " + (dir / "g.json").string() +
                                      " --log-level info --log-level b=debug --log-level src=off");
  ASSERT_EQ(c.status, 0) << c.out;
  EXPECT_THAT(c.out, HasSubstr("[debug] node 'b' (test_log): configure"));
  EXPECT_THAT(c.out, HasSubstr("[debug] node 'b' (test_log): debug seq 0"));
  EXPECT_THAT(c.out, HasSubstr("[info] node 'a' (test_log): info seq 0"));
  EXPECT_THAT(c.out, Not(HasSubstr("node 'a' (test_log): debug")));
  EXPECT_THAT(c.out, Not(HasSubstr("trace seq")));

  // The flag wins over --set; validate takes it too (configure logs at it).
  c = kestrel::test::run_command(kRunner + " validate " + (dir / "g.json").string() +
                                 " --set a.log_level=error --log-level a=debug");
  ASSERT_EQ(c.status, 0) << c.out;
  EXPECT_THAT(c.out, HasSubstr("[debug] node 'a' (test_log): configure"));
  EXPECT_THAT(c.out, Not(HasSubstr("node 'b'")));

  c = kestrel::test::run_command(kRunner + " run " + (dir / "g.json").string() +
                                 " --log-level bb=debug");
  EXPECT_EQ(c.status, 2) << c.out;
  EXPECT_THAT(c.out, HasSubstr("--log-level 'bb=debug': no node 'bb' in " +
                               (dir / "g.json").string() + " (did you mean 'b'?)"));
  c = kestrel::test::run_command(kRunner + " run " + (dir / "g.json").string() +
                                 " --log-level b=loud");
  EXPECT_EQ(c.status, 2) << c.out;
  EXPECT_THAT(c.out, HasSubstr("--log-level expects LEVEL or NODE=LEVEL, LEVEL one of trace, "
                               "debug, info, warn, error or off, got 'b=loud'"));
  std::filesystem::remove_all(dir);
}

}  // namespace
