// The numbers in the report are right: memory attributed to the allocating node, CPU share
// sampled per thread, drops, FPS capping, node metrics, the trace's events.
#include <gtest/gtest.h>
#include <httplib.h>

#include <kestrel/metrics_server.hpp>
#include <map>
#include <regex>
#include <thread>

#include "test_util.hpp"

using kestrel::test::load;

namespace {

// Sanitizers slow the framework's own code by 2-20x, which is real CPU and wall time that
// the accounting rightly reports; the exact-figure checks hold for the optimised build, and
// sanitizer builds run the same graphs for what they check (races, memory errors).
#if defined(KESTREL_SANITIZED)
constexpr bool kFiguresExact = false;
#else
constexpr bool kFiguresExact = true;
#endif

class Accounting : public testing::TestWithParam<std::string> {
 protected:
  kestrel::RunResult run(const std::string& graph, double duration_s = 0, bool trace = false) {
    auto p = load(graph);
    kestrel::RunOptions o;
    o.executor = GetParam();
    o.stats_interval_s = 0.2;
    o.trace = trace;
    if (duration_s > 0) o.duration_s = duration_s;
    auto r = p->run(o);
    EXPECT_TRUE(r.ok) << r.error;
    return r;
  }
};

constexpr std::int64_t kBytes = 100000, kFrames = 100;

std::string alloc_graph(const std::string& kind, int keep, bool hold) {
  std::string g = R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 100, "width": 4, "height": 4}},
    {"id": "alloc", "type": "test_alloc", "inputs": {"image": "src.image"},
     "params": {"bytes": 100000, "keep": )" +
                  std::to_string(keep) + R"(, "kind": ")" + kind + "\"}}";
  if (hold) g += R"(, {"id": "hold", "type": "test_hold", "inputs": {"blob": "alloc.blob"}})";
  return g + "]}";
}

TEST_P(Accounting, BytesKeptByANodeAreItsLiveBytes) {
  auto r = run(alloc_graph("vector", 1000, false));
  if (!r.memory_attributed) GTEST_SKIP() << "a sanitizer owns operator new in this build";
  const auto* a = r.find("alloc");
  const double truth = double(kBytes * kFrames);
  EXPECT_NEAR(double(a->live_bytes), truth, truth * 0.01);
  EXPECT_NEAR(double(a->peak_live_bytes), truth, truth * 0.01);
  EXPECT_GE(a->alloc_bytes, std::uint64_t(truth));
  EXPECT_NEAR(double(a->alloc_bytes), truth, truth * 0.01);
  EXPECT_LT(r.find("src")->live_bytes, 1000);  // a 4x4 frame and little else
}

TEST_P(Accounting, BlocksFreedDownstreamStayDebitedToTheirAllocator) {
  // kind "mat" goes through the counting cv::MatAllocator, not operator new.
  for (const char* kind : {"vector", "mat"}) {
    auto r = run(alloc_graph(kind, 0, true));
    if (!r.memory_attributed && std::string(kind) == "vector") continue;
    const auto* a = r.find("alloc");
    const auto* h = r.find("hold");
    const double truth = double(kBytes * kFrames);
    // hold kept every block until its stop: the allocator's peak is all of them, and once
    // hold freed them the allocator is back to zero.
    EXPECT_NEAR(double(a->peak_live_bytes), truth, truth * 0.01) << kind;
    EXPECT_NEAR(double(a->live_bytes), 0.0, truth * 0.01) << kind;
    EXPECT_LT(h->peak_live_bytes, std::int64_t(truth / 10)) << kind;  // its own vector only
    EXPECT_EQ(h->metrics.at("held"), kFrames) << kind;
  }
}

TEST_P(Accounting, CpuShareOfBusyAndSleepingNodes) {
  // 200 frames a second; `busy` burns 2 ms of each 5 ms period, `nap` sleeps 2 ms.
  auto graph = [](const char* mode) {
    return std::string(R"({"executor": {"max_fps": 200}, "nodes": [
      {"id": "src", "type": "test_counter", "params": {"count": 0, "width": 4, "height": 4}},
      {"id": "n", "type": "test_slow", "inputs": {"image": "src.image"},
       "params": {"micros": 2000, "mode": ")") +
           mode + "\"}}]}";
  };
  auto busy = run(graph("busy"), 1.0);
  if (!kFiguresExact) GTEST_SKIP() << "CPU figures under a sanitizer are not the optimised build's";
  EXPECT_NEAR(busy.find("n")->cpu_share, 0.4, 0.04);
  EXPECT_NEAR(busy.find("n")->run_s / busy.process.wall_s, 0.4, 0.04);
  auto nap = run(graph("sleep"), 1.0);
  EXPECT_LT(nap.find("n")->cpu_share, 0.05);
  EXPECT_NEAR(nap.find("n")->run_s / nap.process.wall_s, 0.4, 0.08);  // wall time, not CPU
  EXPECT_GE(busy.series.size(), 4u);
  for (const auto& s : busy.series) {
    if (s.t_s > 0.3 && s.t_s < 0.95) {
      EXPECT_NEAR(s.nodes[1].cpu_share, 0.4, 0.1) << "at " << s.t_s;
    }
  }
}

TEST_P(Accounting, ATwoInputNodeWaitingForItsSlowInputSleeps) {
  // `sum` gets b at once and a 10 ms later, every 20 ms: waiting for a costs no CPU (a worker
  // that spun whenever any input held a packet burned half a core here).
  auto r = run(R"({"executor": {"max_fps": 50}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 25, "width": 4, "height": 4}},
    {"id": "late", "type": "test_scale", "inputs": {"value": "src.value"}, "params": {"delay_us": 10000}},
    {"id": "sum", "type": "test_add", "inputs": {"a": "late.value", "b": "src.value"}}]})");
  const auto* s = r.find("sum");
  EXPECT_EQ(s->calls, 25u);
  if (!kFiguresExact) GTEST_SKIP() << "CPU figures under a sanitizer are not the optimised build's";
  EXPECT_LT(s->cpu_share, 0.05);
}

TEST_P(Accounting, DropsUnderLatestPolicyAreExact) {
  auto r = run(R"({"executor": {"max_fps": 1000}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 200, "width": 4, "height": 4}},
    {"id": "slow", "type": "test_slow", "params": {"micros": 3000},
     "inputs": {"image": {"from": "src.image", "queue": 1, "policy": "latest"}}}]})");
  const auto* s = r.find("slow");
  EXPECT_EQ(s->calls + s->inputs[0].dropped, 200u);
  EXPECT_EQ(s->inputs[0].received, s->calls);
  if (GetParam() == "pipelined") {
    EXPECT_GT(s->inputs[0].dropped, 100u);  // ~3 of every 4
  }
}

TEST_P(Accounting, FpsCapLowersCpuInProportionAtTheSameCpuPerFrame) {
  // A CPU-bound graph: 8 ms of work per frame, uncapped (~125 fps) and capped at 40 fps.
  auto graph = [](const std::string& fps) {
    return R"({"executor": {"max_fps": )" + fps + R"(}, "nodes": [
      {"id": "src", "type": "test_counter", "params": {"count": 0, "width": 4, "height": 4}},
      {"id": "work", "type": "test_slow", "inputs": {"image": "src.image"},
       "params": {"micros": 8000, "mode": "busy"}}]})";
  };
  auto free = run(graph("0"), 1.2);
  auto capped = run(graph("40"), 1.2);
  if (!kFiguresExact) GTEST_SKIP() << "CPU figures under a sanitizer are not the optimised build's";
  double fps_free = free.process.achieved_fps, fps_capped = capped.process.achieved_fps;
  EXPECT_NEAR(fps_capped, 40, 2);
  double per_frame_free = free.process.cpu_s / double(free.find("work")->calls);
  double per_frame_capped = capped.process.cpu_s / double(capped.find("work")->calls);
  EXPECT_NEAR(per_frame_capped / per_frame_free, 1.0, 0.1);
  EXPECT_NEAR((capped.process.cpu_share / free.process.cpu_share) / (fps_capped / fps_free), 1.0,
              0.1);
}

TEST_P(Accounting, LatencyGrowsAlongTheChain) {
  auto r = run(R"({"executor": {"max_fps": 200}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 100, "width": 4, "height": 4}},
    {"id": "a", "type": "test_slow", "inputs": {"image": "src.image"}, "params": {"micros": 1000}},
    {"id": "b", "type": "test_slow", "inputs": {"image": "a.image"}, "params": {"micros": 1000}}]})");
  double la = r.find("a")->latency_ns.quantile(0.5), lb = r.find("b")->latency_ns.quantile(0.5);
  EXPECT_GT(la, 1.0e6);       // at least a's own sleep
  EXPECT_GT(lb - la, 1.0e6);  // b adds its own
  EXPECT_LT(lb, 20.0e6);
}

TEST_P(Accounting, TraceEventsAreWellFormedAndNest) {
  auto r = run(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 50, "width": 4, "height": 4}},
    {"id": "p", "type": "test_pass", "inputs": {"image": "src.image"}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "p.image"}}]})",
               0, true);
  const auto& events = r.trace["traceEvents"];
  ASSERT_TRUE(events.is_array());
  std::map<int, std::vector<std::pair<double, double>>> by_thread;
  std::map<std::string, int> calls;
  for (const auto& e : events) {
    ASSERT_TRUE(e.contains("ph") && e.contains("pid") && e.contains("name"));
    if (e["ph"] != "X") continue;
    ASSERT_TRUE(e["ts"].is_number() && e["dur"].is_number() && e.contains("tid"));
    EXPECT_GE(e["dur"].get<double>(), 0);
    by_thread[e["tid"].get<int>()].push_back(
        {e["ts"].get<double>(), e["ts"].get<double>() + e["dur"].get<double>()});
    ++calls[e["name"].get<std::string>()];
  }
  EXPECT_EQ(calls["p"], 50);
  EXPECT_EQ(calls["out"], 50);
  EXPECT_EQ(calls["src"], 51);
  for (auto& [tid, spans] : by_thread) {  // calls on one thread never overlap
    std::sort(spans.begin(), spans.end());
    for (std::size_t i = 1; i < spans.size(); ++i)
      EXPECT_LE(spans[i - 1].second, spans[i].first + 0.01);
  }
  EXPECT_EQ(by_thread.size(), GetParam() == "pipelined" ? 3u : 1u);
}

TEST(Metrics, PrometheusScrapeDuringARun) {
  auto p = load(R"({"executor": {"kind": "pipelined", "max_fps": 500}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 0, "width": 4, "height": 4}},
    {"id": "alloc", "type": "test_alloc", "inputs": {"image": "src.image"}, "params": {"bytes": 1000}},
    {"id": "hold", "type": "test_hold", "inputs": {"blob": "alloc.blob"}}]})");
  kestrel::MetricsServer server(*p, "127.0.0.1:0");
  ASSERT_GT(server.port(), 0);
  kestrel::RunResult r;
  std::thread runner([&] { r = p->run(); });
  httplib::Client client("127.0.0.1", server.port());
  std::string body;
  for (int i = 0; i < 50; ++i) {  // until the run has counted something, 5 s at most
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
    auto res = client.Get("/metrics");
    ASSERT_TRUE(res) << "no answer from the metrics server";
    EXPECT_EQ(res->status, 200);
    body = res->body;
    if (body.find("kestrel_node_calls_total{node=\"hold\",type=\"test_hold\"} 0\n") ==
        std::string::npos)
      break;
  }
  p->request_stop();
  runner.join();
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_NE(body.find("# TYPE kestrel_node_calls_total counter"), std::string::npos) << body;
  std::smatch m;
  ASSERT_TRUE(std::regex_search(
      body, m, std::regex(R"(kestrel_node_calls_total\{node="hold",type="test_hold"\} (\d+))")));
  EXPECT_GT(std::stoul(m[1]), 0u);
  EXPECT_TRUE(std::regex_search(
      body,
      std::regex(R"(kestrel_node_metric\{node="hold",type="test_hold",name="held"\} [1-9])")));
  EXPECT_TRUE(std::regex_search(
      body, std::regex(
                R"(kestrel_input_queue_depth\{node="alloc",type="test_alloc",port="image"\} \d)")));
  EXPECT_TRUE(std::regex_search(body, std::regex(R"(kestrel_process_resident_bytes [1-9])")));
}

INSTANTIATE_TEST_SUITE_P(Both, Accounting, testing::Values("sequential", "pipelined"),
                         [](const auto& info) { return info.param; });

}  // namespace
