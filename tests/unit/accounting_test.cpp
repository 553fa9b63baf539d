// The numbers in the report are right: memory attributed to the allocating node, CPU share
// sampled per thread, drops, FPS capping, node metrics, the trace's events.
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <httplib.h>
#include <malloc.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <future>
#include <kestrel/error.hpp>
#include <kestrel/metrics_server.hpp>
#include <limits>
#include <map>
#include <opencv2/core.hpp>
#include <regex>
#include <thread>
#include <utility>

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
  if (!r.memory_attributed) GTEST_SKIP() << "a sanitizer owns the heap in this build";
  const auto* a = r.find("alloc");
  const double truth = double(kBytes * kFrames);
  EXPECT_NEAR(double(a->live_bytes), truth, truth * 0.01);
  EXPECT_NEAR(double(a->peak_live_bytes), truth, truth * 0.01);
  EXPECT_GE(a->alloc_bytes, std::uint64_t(truth));
  EXPECT_NEAR(double(a->alloc_bytes), truth, truth * 0.01);
  EXPECT_LT(r.find("src")->live_bytes, 1000);  // a 4x4 frame and little else
}

// Every way a node's memory comes about is debited to it: operator new, cv::Mat and
// cv::fastMalloc (posix_memalign inside OpenCV), Eigen (malloc inside Eigen), and the malloc
// family called directly. A cv::Mat is counted once (its allocator no longer debits it on top
// of the malloc it makes).
TEST_P(Accounting, EveryAllocationPathIsDebitedToTheNode) {
  for (const char* kind : {"vector", "mat", "eigen", "fastmalloc", "malloc", "calloc", "realloc",
                           "posix_memalign", "aligned_alloc"}) {
    auto r = run(alloc_graph(kind, 1000, false));
    if (!r.memory_attributed) GTEST_SKIP() << "a sanitizer owns the heap in this build";
    const auto* a = r.find("alloc");
    const double truth = double(kBytes * kFrames);
    EXPECT_NEAR(double(a->live_bytes), truth, truth * 0.01) << kind;
    EXPECT_NEAR(double(a->peak_live_bytes), truth, truth * 0.01) << kind;
    if (std::string(kind) == "realloc") {  // 6250, 12500, ... 100000 bytes: each step counts
      EXPECT_NEAR(double(a->alloc_bytes), truth * 1.9375, truth * 0.02) << kind;
    } else {
      EXPECT_NEAR(double(a->alloc_bytes), truth, truth * 0.01) << kind;
    }
    EXPECT_LT(r.find("src")->live_bytes, 1000) << kind;
  }
}

// A resize is an allocation by the node that makes it: the grown block moves to it, and the
// old size is credited to the node that allocated the block.
TEST_P(Accounting, ReallocMovesTheBlockToTheNodeThatGrewIt) {
  auto r = run(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 100, "width": 4, "height": 4}},
    {"id": "alloc", "type": "test_alloc", "inputs": {"image": "src.image"},
     "params": {"bytes": 50000, "kind": "malloc"}},
    {"id": "hold", "type": "test_hold", "inputs": {"blob": "alloc.blob"},
     "params": {"grow_to": 200000}}]})");
  if (!r.memory_attributed) GTEST_SKIP() << "a sanitizer owns the heap in this build";
  const auto* a = r.find("alloc");
  const auto* h = r.find("hold");
  const double made = 100 * 50000.0, grown = 100 * 200000.0;
  EXPECT_NEAR(double(a->alloc_bytes), made, made * 0.01);
  EXPECT_NEAR(double(a->live_bytes), 0.0, made * 0.01);
  EXPECT_NEAR(double(h->alloc_bytes), grown, grown * 0.01);
  EXPECT_NEAR(double(h->peak_live_bytes), grown, grown * 0.01);
  EXPECT_NEAR(double(h->live_bytes), 0.0, grown * 0.01);  // freed in its stop()
}

TEST_P(Accounting, BlocksFreedDownstreamStayDebitedToTheirAllocator) {
  for (const char* kind : {"vector", "mat", "malloc"}) {
    auto r = run(alloc_graph(kind, 0, true));
    if (!r.memory_attributed) GTEST_SKIP() << "a sanitizer owns the heap in this build";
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
  // `busy` burns 2 ms of its thread's CPU time a call, however loaded the machine: its share
  // is 2 ms times the calls made per second (0.4 at the full 200 fps), and its wall time in
  // process at least that CPU time.
  const auto* b = busy.find("n");
  const double expected = 0.002 * double(b->calls) / busy.process.run.wall_s;
  EXPECT_GT(b->calls, 100u);
  EXPECT_NEAR(b->cpu_share, expected, 0.1 * expected);
  EXPECT_GE(b->run_s, 0.95 * b->cpu_s);
  auto nap = run(graph("sleep"), 1.0);
  EXPECT_LT(nap.find("n")->cpu_share, 0.05);
  EXPECT_GE(nap.find("n")->run_s / nap.process.run.wall_s, 0.3);  // wall time, not CPU
  EXPECT_GE(busy.series.size(), 4u);
  // Each interval's share is 2 ms a call made in it. On a loaded machine the calls bunch (a
  // preempted thread catches up in the next interval), so each interval has its own expected
  // share; a call that straddles the interval's end is a call's worth either way.
  for (std::size_t k = 1; k < busy.series.size(); ++k) {
    const auto& s = busy.series[k];
    if (s.t_s <= 0.3 || s.t_s >= 0.95) continue;
    const double dt = s.t_s - busy.series[k - 1].t_s;
    const double own = 0.002 * double(s.nodes[1].calls) / dt;
    EXPECT_NEAR(s.nodes[1].cpu_share, own, 0.25 * own + 0.002 / dt)
        << "at " << s.t_s << " s, " << s.nodes[1].calls << " calls in " << dt << " s";
  }
}

// A thread's CPU is split between its nodes by their wall time on it, past 2^31 ns (2.1 s) of
// one node's too: it once wrapped there, and the long node took all of the short one's CPU.
TEST_P(Accounting, CpuSplitHoldsPastTwoSecondsOfOneNodesWallTime) {
  if (GetParam() == "pipelined") GTEST_SKIP() << "one node a thread: no split";
  // One pool worker, so that both nodes share it as they share the sequential executor's
  // thread: over two workers that a loaded machine preempts unevenly, a split by wall time
  // is only as good as their shares of the cores are even.
  auto r = run(R"({"executor": {"threads": 1}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 20, "width": 4, "height": 4}},
    {"id": "long", "type": "test_slow", "inputs": {"image": "src.image"},
     "params": {"micros": 120000, "mode": "busy"}},
    {"id": "short", "type": "test_slow", "inputs": {"image": "long.image"},
     "params": {"micros": 10000, "mode": "busy"}}]})");
  if (!kFiguresExact) GTEST_SKIP() << "CPU figures under a sanitizer are not the optimised build's";
  const auto* lng = r.find("long");
  const auto* shrt = r.find("short");
  ASSERT_EQ(shrt->calls, 20u);
  EXPECT_GE(lng->run_s, 2.4);
  EXPECT_NEAR(lng->cpu_s, 2.4, 0.24);
  EXPECT_NEAR(shrt->cpu_s, 0.2, 0.04);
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
  // The run phase's: the process's own figures count from its start, the earlier tests too.
  auto share = [](const kestrel::ProcessStats& p) { return p.run.cpu_s / p.run.wall_s; };
  double per_frame_free = free.process.run.cpu_s / double(free.find("work")->calls);
  double per_frame_capped = capped.process.run.cpu_s / double(capped.find("work")->calls);
  EXPECT_NEAR(per_frame_capped / per_frame_free, 1.0, 0.1);
  EXPECT_NEAR((share(capped.process) / share(free.process)) / (fps_capped / fps_free), 1.0, 0.1);
}

TEST_P(Accounting, LatencyGrowsAlongTheChain) {
  auto r = run(R"({"executor": {"max_fps": 200}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 100, "width": 4, "height": 4}},
    {"id": "a", "type": "test_slow", "inputs": {"image": "src.image"}, "params": {"micros": 1000}},
    {"id": "b", "type": "test_slow", "inputs": {"image": "a.image"}, "params": {"micros": 1000}}]})");
  double la = r.find("a")->latency_ns.quantile(0.5), lb = r.find("b")->latency_ns.quantile(0.5);
  EXPECT_GT(la, 1.0e6);       // at least a's own sleep
  // b adds its own. Medians of two distributions: under load a's median holds waits that b's
  // does not repeat (measured 0.995 ms once), so within a tenth of the sleep.
  EXPECT_GT(lb - la, 0.9e6);
  EXPECT_LT(lb, 20.0e6);
}

TEST_P(Accounting, WaitBlockedAndQueuedTimesSayWhereTheTimeWent) {
  // A fast source held back by a 2 ms stage behind a one-packet queue, and a sink after it:
  // the source waits for room (blocked), the sink for input (wait). A loaded machine adds to
  // those two, so they are checked from below; what is checked from above holds by
  // construction. Two pool workers, whatever the cores: with one, the source's time would be
  // queued for the worker rather than blocked.
  auto r = run(R"({"executor": {"threads": 2}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 50, "width": 4, "height": 4}},
    {"id": "slow", "type": "test_slow", "params": {"micros": 2000},
     "inputs": {"image": {"from": "src.image", "queue": 1}}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "slow.image"}}]})");
  const auto *src = r.find("src"), *slow = r.find("slow"), *out = r.find("out");
  ASSERT_EQ(out->calls, 50u);
  ASSERT_GE(slow->run_s, 0.1);  // 50 sleeps of 2 ms
  if (GetParam() == "sequential") {  // one thread: nothing waits, it is simply not running
    for (const auto* n : {src, slow, out}) {
      EXPECT_EQ(n->wait_s, 0) << n->id;
      EXPECT_EQ(n->blocked_s, 0) << n->id;
      EXPECT_EQ(n->queued_s, 0) << n->id;
    }
    return;
  }
  if (GetParam() == "pool") {
    // Room downstream comes while the source waits; then it waits for a worker, and on a
    // loaded machine (workers descheduled) that part grows at the blocked part's expense
    // (measured under load: 0.041 s blocked of a 0.109 s stage).
    EXPECT_GE(src->blocked_s + src->queued_s, 0.5 * slow->run_s);
    EXPECT_GE(src->blocked_s, 0.1 * slow->run_s);
  } else {
    EXPECT_GE(src->blocked_s, 0.5 * slow->run_s);
  }
  EXPECT_GE(out->wait_s, 0.5 * slow->run_s);
  EXPECT_LT(slow->blocked_s, 0.5 * slow->run_s);  // the sink never keeps it waiting long
  if (GetParam() != "pool") {
    EXPECT_EQ(src->queued_s, 0);
    return;
  }
  // The pool's phases do not overlap for a node whose calls do not: they add up to no more
  // than the run.
  const double wall = r.process.run.wall_s;
  for (const auto* n : {src, slow, out}) {
    EXPECT_LE(n->run_s + n->wait_s + n->blocked_s + n->queued_s, 1.02 * wall + 0.005) << n->id;
  }
  // One worker and two 2 ms branches per frame: one of them waits for the worker while the
  // other runs, 2 ms a frame.
  auto q = run(R"({"executor": {"threads": 1}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 30, "width": 4, "height": 4}},
    {"id": "a", "type": "test_slow", "inputs": {"image": "src.image"}, "params": {"micros": 2000}},
    {"id": "b", "type": "test_slow", "inputs": {"image": "src.image"}, "params": {"micros": 2000}}]})");
  EXPECT_GE(q.find("a")->queued_s + q.find("b")->queued_s, 0.5 * 30 * 0.002);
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
  // The executor's threads and the start()/stop() track: one per node (pipelined), the one
  // thread (sequential), or the pool's workers that ran a call (at least one).
  if (GetParam() == "pool") {
    EXPECT_GE(by_thread.size(), 2u);
    EXPECT_LE(by_thread.size(), 1u + std::max(1u, std::thread::hardware_concurrency()));
  } else {
    EXPECT_EQ(by_thread.size(), GetParam() == "pipelined" ? 4u : 2u);
  }
}

// What OpenCV's parallel_for_ runs on its workers for a node is the node's CPU time and
// memory, in start() as in process(): Kestrel is OpenCV's parallel backend.
TEST_P(Accounting, OpenCvParallelWorkIsTheCallingNodes) {
  const int threads = cv::getNumThreads();
  cv::setNumThreads(3);  // two workers beside the caller, whatever this machine's cores
  // 100 frames; each burns 4 ms of CPU time in 8 stripes that allocate 1000 bytes each.
  auto r = run(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 100, "width": 4, "height": 4}},
    {"id": "n", "type": "test_slow", "inputs": {"image": "src.image"},
     "params": {"micros": 4000, "mode": "parallel", "stripes": 8, "stripe_bytes": 1000,
                "start_micros": 200000}}]})");
  cv::setNumThreads(threads);
  const auto* n = r.find("n");
  ASSERT_EQ(n->calls, 100u);
  // Before Kestrel ran OpenCV's regions, the caller's share of the stripes was all a node got:
  // a third of it here. OpenCV's workers and the caller also spin a while waiting for each
  // other before they sleep (its pool's active wait), longer on a loaded machine (0.447 s and
  // a start of 0.285 s in runs beside other tests): that CPU is the node's too, so only a
  // double count is too much.
  EXPECT_GE(n->cpu_s, 0.36);
  EXPECT_LE(n->cpu_s, 0.7);
  EXPECT_GE(n->start.cpu_s, 0.18);
  EXPECT_LE(n->start.cpu_s, 0.35);
  if (r.memory_attributed) {
    EXPECT_GE(n->alloc_count, 800u);
    EXPECT_GE(n->alloc_bytes, 800000u);
    EXPECT_LT(r.find("src")->alloc_bytes, 100000u);
  }
}

// start() and stop() are accounted per node (wall, CPU, allocations), in the process's phases,
// in the series while they run and in the trace; a metric published in stop() reaches the
// report and the last sample.
TEST_P(Accounting, StartAndStopAreAccountedPerNode) {
  auto r = run(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 20, "width": 4, "height": 4}},
    {"id": "slow", "type": "test_slow", "inputs": {"image": "src.image"},
     "params": {"micros": 0, "mode": "busy", "start_micros": 300000, "stop_micros": 500000}},
    {"id": "alloc", "type": "test_alloc", "inputs": {"image": "slow.image"},
     "params": {"bytes": 1000, "stop_bytes": 5000000}}]})",
               0, true);
  const auto* slow = r.find("slow");
  const auto* alloc = r.find("alloc");
  EXPECT_EQ(slow->calls, 20u);
  EXPECT_GE(slow->start.wall_s, 0.3);
  EXPECT_GE(slow->stop.wall_s, 0.5);
  EXPECT_LT(slow->run_s, 0.1);  // process calls only
  EXPECT_GE(r.process.start.wall_s, 0.3);
  EXPECT_GE(r.process.stop.wall_s, 0.5);
  // The process's wall and CPU time count from its start, so they hold every phase.
  EXPECT_GE(r.process.wall_s,
            r.process.start.wall_s + r.process.run.wall_s + r.process.stop.wall_s);
  EXPECT_GE(r.process.cpu_s, r.process.start.cpu_s + r.process.run.cpu_s + r.process.stop.cpu_s);
  EXPECT_EQ(alloc->metrics.at("stop_bytes"), 5000000);
  ASSERT_FALSE(r.series.empty());
  EXPECT_EQ(r.series.front().phase, "start");
  EXPECT_EQ(r.series.back().phase, "stop");
  EXPECT_EQ(r.series.back().nodes[2].metrics.at("stop_bytes"), 5000000);
  // The trace has both calls, on their own track.
  double start_us = 0, stop_us = 0;
  for (const auto& e : r.trace["traceEvents"]) {
    if (e["name"] == "slow start") start_us = e["dur"].get<double>();
    if (e["name"] == "slow stop") stop_us = e["dur"].get<double>();
  }
  EXPECT_NEAR(start_us, slow->start.wall_s * 1e6, 1.0);
  EXPECT_NEAR(stop_us, slow->stop.wall_s * 1e6, 1.0);
  if (r.memory_attributed) {
    EXPECT_NEAR(double(alloc->stop.alloc_bytes), 5e6, 5e6 * 0.01);
    EXPECT_GE(alloc->stop.alloc_count, 1u);
    EXPECT_GE(alloc->peak_live_bytes, 5000000);
    EXPECT_LT(slow->start.alloc_bytes, 1000u);
  }
  // `slow` burns 0.3 s and 0.5 s of its thread's CPU time (not wall time: a loaded machine
  // gives the same figures).
  EXPECT_NEAR(slow->start.cpu_s, 0.3, 0.02);
  EXPECT_NEAR(slow->stop.cpu_s, 0.5, 0.02);
  EXPECT_GE(r.process.start.cpu_s, slow->start.cpu_s * 0.99);
  EXPECT_GE(r.process.stop.cpu_s, slow->stop.cpu_s * 0.99);
  if (!kFiguresExact) GTEST_SKIP() << "CPU figures under a sanitizer are not the optimised build's";
  // The series' CPU of `slow`, summed over the intervals, is its start, run and stop CPU.
  double series_cpu = 0, t = 0;
  for (const auto& sample : r.series) {
    series_cpu += sample.nodes[1].cpu_share * (sample.t_s - t);
    t = sample.t_s;
  }
  double total = slow->start.cpu_s + slow->cpu_s + slow->stop.cpu_s;
  EXPECT_NEAR(series_cpu, total, 0.05 * total);
  // A sample taken while stop() still ran (not the last, after it) saw it burn: the CPU time
  // of a call under way is attributed as it goes.
  bool seen_stopping = false;
  for (std::size_t i = 0; i + 1 < r.series.size(); ++i) {
    if (r.series[i].phase == "stop" && r.series[i].nodes[1].cpu_share > 0.2) seen_stopping = true;
  }
  EXPECT_TRUE(seen_stopping);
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

// The metrics server bounds what a client can make it hold or wait for.
int connect_to(int port) {
  int fd = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  if (fd < 0 || ::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
    if (fd >= 0) ::close(fd);
    return -1;
  }
  return fd;
}

std::uint64_t rss_bytes() {
  std::ifstream in("/proc/self/statm");
  std::uint64_t size = 0, resident = 0;
  in >> size >> resident;
  return resident * std::uint64_t(sysconf(_SC_PAGESIZE));
}

// Sends `head`, then `filler` bytes over and over (up to `limit` in all) until the server
// answers or closes; returns the answer's status line.
std::string send_until_answered(int port, const std::string& head, char filler, std::size_t limit) {
  int fd = connect_to(port);
  if (fd < 0) return "no connection";
  std::string chunk(64 * 1024, filler);
  bool open = ::send(fd, head.data(), head.size(), MSG_NOSIGNAL) == ssize_t(head.size());
  for (std::size_t sent = 0; open && sent < limit;) {
    pollfd p{fd, POLLIN | POLLOUT, 0};
    if (::poll(&p, 1, -1) < 0) break;  // the server answers or takes more: no timeout
    if (p.revents & (POLLIN | POLLHUP | POLLERR)) break;
    ssize_t n = ::send(fd, chunk.data(), chunk.size(), MSG_NOSIGNAL | MSG_DONTWAIT);
    if (n < 0 && errno != EAGAIN) break;  // the server closed
    if (n > 0) sent += std::size_t(n);
  }
  std::string answer;
  char buf[512];
  for (ssize_t n;
       answer.find("\r\n") == std::string::npos && (n = ::recv(fd, buf, sizeof buf, 0)) > 0;)
    answer.append(buf, std::size_t(n));
  ::close(fd);
  return answer.substr(0, answer.find("\r\n"));
}

TEST(Metrics, AnOversizedRequestIsAnsweredWithoutBeingReadWhole) {
  auto p = load(R"({"nodes": [{"id": "src", "type": "test_counter", "params": {"count": 1}}]})");
  kestrel::MetricsServer server(*p, "127.0.0.1:0");
  const std::uint64_t before = rss_bytes();
  // A 64 MB request line: refused once it passes 8 KiB, while the client is still sending.
  EXPECT_EQ(send_until_answered(server.port(), "GET /", 'a', std::size_t(64) << 20),
            "HTTP/1.1 414 URI Too Long");
  // 64 MB of headers.
  EXPECT_EQ(send_until_answered(server.port(), "GET /metrics HTTP/1.1\r\nX-Big: ", 'b',
                                std::size_t(64) << 20),
            "HTTP/1.1 431 Request Header Fields Too Large");
  // A body past the payload limit.
  EXPECT_EQ(send_until_answered(server.port(),
                                "POST /metrics HTTP/1.1\r\nContent-Length: 67108864\r\n\r\n", 'c',
                                std::size_t(64) << 20),
            "HTTP/1.1 413 Payload Too Large");
  EXPECT_LT(rss_bytes(), before + (std::uint64_t(16) << 20));  // none of it was kept
  httplib::Client client("127.0.0.1", server.port());
  auto res = client.Get("/metrics");
  ASSERT_TRUE(res);
  EXPECT_EQ(res->status, 200);
}

TEST(Metrics, IdleConnectionsDoNotKeepMetricsFromAnswering) {
  auto p = load(R"({"nodes": [{"id": "src", "type": "test_counter", "params": {"count": 1}}]})");
  kestrel::MetricsServer server(*p, "127.0.0.1:0");
  std::vector<int> idle;  // more than the server's workers and its connection limit
  for (int i = 0; i < 300; ++i) {
    int fd = connect_to(server.port());
    ASSERT_GE(fd, 0) << "connection " << i;
    idle.push_back(fd);
  }
  // Within the client's read timeout (5 s), the server's own for a request.
  httplib::Client client("127.0.0.1", server.port());
  client.set_read_timeout(5, 0);
  auto res = client.Get("/metrics");
  for (int fd : idle) ::close(fd);
  ASSERT_TRUE(res) << "no answer while 300 connections sat idle";
  EXPECT_EQ(res->status, 200);
  EXPECT_NE(res->body.find("kestrel_node_calls_total"), std::string::npos);
}

// The malloc family as Kestrel provides it keeps glibc's contract (the node tests above check
// what it counts). Under a sanitizer the sanitizer's allocator is tested instead, on the valid
// calls only: it reports an invalid one (a bad alignment, an overflowing size) as an error.
#if !defined(KESTREL_SANITIZED)
constexpr bool kOurMalloc = true;
#else
constexpr bool kOurMalloc = false;
#endif

// Volatile, so that the compiler does not see (and warn about) the sizes meant to fail.
volatile std::size_t kHuge = std::numeric_limits<std::size_t>::max();

bool aligned(const void* p, std::size_t a) { return reinterpret_cast<std::uintptr_t>(p) % a == 0; }

TEST(Allocator, UsableSizeIsTheSizeAskedFor) {
  void* p = std::malloc(1000);
  ASSERT_NE(p, nullptr);
  if (kOurMalloc) {
    EXPECT_EQ(malloc_usable_size(p), 1000u);
  } else {
    EXPECT_GE(malloc_usable_size(p), 1000u);
  }
  std::free(p);
  EXPECT_EQ(malloc_usable_size(nullptr), 0u);
  std::free(nullptr);
}

TEST(Allocator, AlignedFamiliesAlign) {
  void* p = nullptr;
  ASSERT_EQ(posix_memalign(&p, 4096, 100), 0);
  EXPECT_TRUE(aligned(p, 4096));
  std::memset(p, 1, 100);
  std::free(p);
  if (kOurMalloc) {
    EXPECT_EQ(posix_memalign(&p, 24, 100), EINVAL);  // not a power of two
    EXPECT_EQ(posix_memalign(&p, 4, 100), EINVAL);   // not a multiple of sizeof(void*)
    errno = 0;
    EXPECT_EQ(aligned_alloc(24, 100), nullptr);
    EXPECT_EQ(errno, EINVAL);
    void* m = memalign(100, 10);  // rounded up to 128, as glibc does
    ASSERT_NE(m, nullptr);
    EXPECT_TRUE(aligned(m, 128));
    std::free(m);
  }
  void* q = aligned_alloc(64, 1024);
  ASSERT_NE(q, nullptr);
  EXPECT_TRUE(aligned(q, 64));
  std::free(q);
  void* m = memalign(256, 10);
  ASSERT_NE(m, nullptr);
  EXPECT_TRUE(aligned(m, 256));
  std::free(m);
  const std::size_t page = std::size_t(sysconf(_SC_PAGESIZE));
  void* v = valloc(10);
  ASSERT_NE(v, nullptr);
  EXPECT_TRUE(aligned(v, page));
  std::free(v);
  void* pv = pvalloc(1);
  ASSERT_NE(pv, nullptr);
  EXPECT_TRUE(aligned(pv, page));
  EXPECT_GE(malloc_usable_size(pv), page);  // pvalloc rounds the size up to a page
  std::free(pv);
  void* big = nullptr;  // more than the header: the alignment still holds
  ASSERT_EQ(posix_memalign(&big, 1 << 16, 1 << 20), 0);
  EXPECT_TRUE(aligned(big, 1 << 16));
  std::memset(big, 1, 1 << 20);
  std::free(big);
}

TEST(Allocator, CallocZeroesAndRefusesAnOverflow) {
  if (kOurMalloc) {
    errno = 0;
    void* p = std::calloc(kHuge / 2 + 1, 2);
    EXPECT_EQ(p, nullptr);
    EXPECT_EQ(errno, ENOMEM);
  }
  auto* z = static_cast<unsigned char*>(std::calloc(1 << 20, 3));
  ASSERT_NE(z, nullptr);
  EXPECT_EQ(std::count(z, z + (3 << 20), 0), 3 << 20);
  std::free(z);
}

TEST(Allocator, ReallocKeepsTheContents) {
  auto* p = static_cast<unsigned char*>(std::realloc(nullptr, 100));  // as malloc
  ASSERT_NE(p, nullptr);
  for (int i = 0; i < 100; ++i) p[i] = static_cast<unsigned char>(i);
  p = static_cast<unsigned char*>(std::realloc(p, 1 << 20));
  ASSERT_NE(p, nullptr);
  for (int i = 0; i < 100; ++i) ASSERT_EQ(p[i], i);
  p = static_cast<unsigned char*>(std::realloc(p, 10));
  ASSERT_NE(p, nullptr);
  for (int i = 0; i < 10; ++i) ASSERT_EQ(p[i], i);
  if (kOurMalloc) {
    EXPECT_EQ(malloc_usable_size(p), 10u);
  }
  std::free(p);
  void* a = nullptr;  // an over-aligned block grows into an ordinary one, contents kept
  ASSERT_EQ(posix_memalign(&a, 256, 64), 0);
  std::memset(a, 7, 64);
  auto* b = static_cast<unsigned char*>(std::realloc(a, 4096));
  ASSERT_NE(b, nullptr);
  EXPECT_EQ(std::count(b, b + 64, 7), 64);
  std::free(b);
  if (!kOurMalloc) return;
  errno = 0;
  void* small = std::malloc(16);
  void* grown = std::realloc(small, kHuge - 8);
  EXPECT_EQ(grown, nullptr);
  EXPECT_EQ(errno, ENOMEM);
  std::free(grown ? grown : small);  // still valid after a failed realloc
  EXPECT_EQ(reallocarray(nullptr, kHuge, 2), nullptr);
}

#if !defined(KESTREL_SANITIZED)
extern "C" void* __libc_malloc(std::size_t);
// A block glibc made without us (none does where libkestrel is loaded from the start, but it
// costs one compare to be safe) goes back to glibc, uncounted, whichever of ours frees it.
TEST(Allocator, ABlockFromGlibcItselfGoesBackToIt) {
  void* p = __libc_malloc(100);
  ASSERT_NE(p, nullptr);
  EXPECT_GE(malloc_usable_size(p), 100u);
  std::memset(p, 1, 100);
  p = std::realloc(p, 10000);
  ASSERT_NE(p, nullptr);
  std::free(p);
}
#endif

TEST(Allocator, ThreadsAllocatingAtOnceLeaveNothingBehind) {
  // Eight threads allocate and free in every way at once; the attributed figures of the
  // nodes around are exact (the node tests), here nothing crashes or corrupts the heap.
  std::vector<std::thread> threads;
  for (int t = 0; t < 8; ++t) {
    threads.emplace_back([t] {
      std::vector<void*> blocks;
      for (int i = 0; i < 20000; ++i) {
        std::size_t n = std::size_t(16 + (i * 37 + t) % 3000);
        void* p = nullptr;
        switch (i % 4) {
          case 0:
            p = std::malloc(n);
            break;
          case 1:
            p = std::calloc(n, 1);
            break;
          case 2:
            p = aligned_alloc(64, (n + 63) / 64 * 64);
            break;
          default:
            p = std::realloc(blocks.empty() ? nullptr : blocks.back(), n);
            if (!blocks.empty()) blocks.pop_back();
        }
        ASSERT_NE(p, nullptr);
        static_cast<char*>(p)[n - 1] = 1;
        blocks.push_back(p);
        if (blocks.size() > 64) {
          std::free(blocks.front());
          blocks.erase(blocks.begin());
        }
      }
      for (void* p : blocks) std::free(p);
    });
  }
  for (auto& t : threads) t.join();
}

// glibc's heap thresholds are libkestrel's (memory.cpp): heap memory freed is kept for the
// next blocks, not handed back to the kernel and faulted in again. Here a thread allocates
// 960 blocks (23 MiB), each the size of a 176x144 mono8 sensor_msgs/msg/Image sample, in its
// own heap; another frees them in the order they came (as images that view DDS samples free
// them); then the first allocates them again.
TEST(Allocator, FreedHeapMemoryIsKeptForTheNextBlocks) {
  auto r = load(R"({"nodes": [{"id": "src", "type": "test_counter", "params": {"count": 1}}]})")
               ->run({});
  if (r.heap_policy == "environment")
    GTEST_SKIP() << "GLIBC_TUNABLES or a MALLOC_*_ variable sets the heap's thresholds";
  if (!r.memory_attributed) {
    EXPECT_EQ(r.heap_policy, "sanitizer");
    GTEST_SKIP() << "a sanitizer owns the heap in this build";
  }
  EXPECT_EQ(r.heap_policy, "kestrel");
  EXPECT_EQ(r.heap_trim_threshold, std::uint64_t(64) << 20);
  EXPECT_EQ(r.heap_mmap_threshold, std::uint64_t(32) << 20);

  constexpr std::size_t kSize = 25400, kBlocks = 960;
  std::vector<void*> blocks(kBlocks, nullptr);
  auto fill = [&] {
    for (void*& p : blocks) {
      if (!(p = std::malloc(kSize))) return false;
      std::memset(p, 1, kSize);
    }
    return true;
  };
  auto free_all = [&] {
    for (void*& p : blocks) std::free(std::exchange(p, nullptr));
  };
  std::promise<void> filled, freed;
  bool first = false, second = false;
  long taken = 0;
  std::thread allocator([&] {
    first = fill();
    filled.set_value();
    freed.get_future().wait();
    rusage before{}, after{};
    getrusage(RUSAGE_THREAD, &before);
    second = fill();
    getrusage(RUSAGE_THREAD, &after);
    taken = after.ru_minflt - before.ru_minflt;
  });
  filled.get_future().wait();
  free_all();  // on this thread, into the allocator's heap
  freed.set_value();
  allocator.join();
  free_all();
  ASSERT_TRUE(first && second) << "malloc failed";
  // 5 900 (a page each 4 KiB) where glibc gives the pages back; none where they were kept.
  EXPECT_LT(taken, 200) << "page faults allocating " << kBlocks << " blocks of " << kSize
                        << " bytes again";
}

// Memory tags are reused once a pipeline is destroyed: graphs built and destroyed in a loop,
// more nodes in all than there are tags, give every node figures of its own. A block of a
// destroyed node freed later (held here through a tap) is not credited to the node that has
// its tag now.
TEST(MemoryTags, ReusedOnceAPipelineIsDestroyedEveryNodeItsOwn) {
  constexpr int kNodes = 2500, kGraphs = 7;  // 17,500 nodes, more than the 16,384 tags
  std::vector<kestrel::Packet> late;         // a block of the previous graph, freed later
  for (int g = 0; g < kGraphs; ++g) {
    std::string text = R"({"executor": {"kind": "sequential"}, "nodes": [
      {"id": "src", "type": "test_counter", "params": {"count": 1, "width": 2, "height": 2}})";
    auto bytes = [&](int k) { return 64 + 8 * ((k + g) % 500); };
    for (int k = 0; k < kNodes; ++k) {
      text += ",\n{\"id\": \"a" + std::to_string(k) +
              R"(", "type": "test_alloc", "inputs": {"image": "src.image"}, "params": {"bytes": )" +
              std::to_string(bytes(k)) + R"(, "keep": 1, "kind": "malloc"}})";
    }
    auto p = load(text + "]}");
    late.clear();  // after the load: its tag is some node's of this graph by now
    kestrel::test::Collector tapped;
    for (int k = 0; k < kNodes; k += 97) p->tap("a" + std::to_string(k) + ".blob", tapped.fn());
    kestrel::RunOptions o;
    o.stats_interval_s = 0;
    auto r = p->run(o);
    ASSERT_TRUE(r.ok) << r.error;
    late = tapped.packets;
    p.reset();
    // Reuse itself is MemoryTags.RunningOutIsAnErrorAtLoadNamingHowMany's too; without
    // attribution (a sanitizer) there are no figures to check, and the loop is slow there.
    if (!r.memory_attributed) GTEST_SKIP() << "a sanitizer owns the heap in this build";
    // Each node keeps one block of its own size and its blob: the same overhead for all.
    const auto* first = r.find("a0");
    const std::int64_t overhead = first->live_bytes - bytes(0);
    EXPECT_GE(overhead, 0);
    EXPECT_LT(overhead, 1024);
    for (int k = 0; k < kNodes; ++k) {
      const auto* n = r.find("a" + std::to_string(k));
      ASSERT_EQ(n->live_bytes - bytes(k), overhead) << "graph " << g << " node a" << k;
      ASSERT_EQ(n->alloc_count, first->alloc_count) << "graph " << g << " node a" << k;
    }
  }
}

TEST(MemoryTags, RunningOutIsAnErrorAtLoadNamingHowMany) {
  std::string text = R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 1, "width": 2, "height": 2}})";
  for (int k = 0; k < 8191; ++k)
    text += ",{\"id\": \"p" + std::to_string(k) +
            R"(", "type": "test_pass", "inputs": {"image": "src.image"}})";
  text += "]}";
  auto decl = kestrel::test::parse(text);
  std::vector<std::unique_ptr<kestrel::Pipeline>> alive;  // 8,192 nodes each
  std::string error;
  for (int i = 0; i < 3 && error.empty(); ++i) {
    try {
      alive.push_back(kestrel::Pipeline::from_decl(decl, kestrel::test::registry()));
    } catch (const kestrel::Error& e) {
      error = e.what();
    }
  }
  EXPECT_EQ(alive.size(), 1u);  // 8,192 nodes; a second graph would pass 16,383
  EXPECT_THAT(error, testing::HasSubstr("has 8192 nodes, but memory accounting has room for "
                                        "8191 more: 8192 nodes of pipelines not yet destroyed"));
  alive.pop_back();  // one destroyed: its tags serve the next graph
  EXPECT_NO_THROW(alive.push_back(kestrel::Pipeline::from_decl(decl, kestrel::test::registry())));
}

INSTANTIATE_TEST_SUITE_P(All, Accounting, testing::Values("sequential", "pipelined", "pool"),
                         [](const auto& info) { return info.param; });

}  // namespace
