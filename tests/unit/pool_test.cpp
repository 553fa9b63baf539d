// The pool executor's own expectations, beyond those all three executors share
// (executor_test.cpp): a node's calls never overlap unless it is reentrant, a reentrant node's
// do and its outputs still leave in order, executor.threads, and idle workers that sleep.
// The reentrant test node's waits make overlaps happen for certain, not by chance. Also run
// under ThreadSanitizer in CI.
#include <gtest/gtest.h>
#include <sched.h>

#include <string>
#include <vector>

#include "test_util.hpp"

using kestrel::test::Collector;
using kestrel::test::graph_error;
using kestrel::test::load;
using testing::HasSubstr;

namespace {

// A graph under the pool executor with `threads` workers (0: the default) and these nodes.
std::string pool_graph(int threads, const std::string& nodes, const std::string& extra = "") {
  std::string e = R"({"kind": "pool")";
  if (threads > 0) e += R"(, "threads": )" + std::to_string(threads);
  return R"({"executor": )" + e + extra + R"(}, "nodes": [)" + nodes + "]}";
}

// A metric a node published; null if it published none by that name.
nlohmann::json metric(const kestrel::RunResult& r, const std::string& node,
                      const std::string& name) {
  const kestrel::NodeStats* n = r.find(node);
  if (n == nullptr) return nullptr;
  auto it = n->metrics.find(name);
  return it == n->metrics.end() ? nlohmann::json() : it->second;
}

std::vector<std::uint64_t> seqs_to(std::uint64_t n) {
  std::vector<std::uint64_t> v(n);
  for (std::uint64_t i = 0; i < n; ++i) v[i] = i;
  return v;
}

// A source of small frames: its work is next to nothing, so it feeds the nodes behind it as
// fast as the workers take.
std::string source(int count) {
  return R"({"id": "src", "type": "test_counter", "params": {"count": )" + std::to_string(count) +
         R"(, "width": 8, "height": 8}})";
}

// Four workers, a fast source and three nodes that are not reentrant, two of them side by side
// on the same frames: each node's calls run one at a time, and each is called for every frame.
TEST(Pool, CallsOfANodeThatIsNotReentrantNeverOverlap) {
  auto p = load(pool_graph(4, source(200) + R"(,
    {"id": "s1", "type": "test_serial", "inputs": {"image": "src.image"}},
    {"id": "s2", "type": "test_serial", "inputs": {"image": "s1.image"}},
    {"id": "s3", "type": "test_serial", "inputs": {"image": "src.image"}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "s2.image"}})"));
  Collector seen;
  p->tap("s2.image", seen.fn());
  auto r = p->run();
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(r.executor, "pool");
  for (const char* id : {"s1", "s2", "s3"}) {
    EXPECT_EQ(metric(r, id, "max_concurrent"), 1) << id;
    EXPECT_EQ(metric(r, id, "calls"), 200) << id;
    EXPECT_EQ(r.find(id)->calls, 200u) << id;
  }
  EXPECT_EQ(seen.seqs(), seqs_to(200));
}

// The first call of the reentrant node waits until a second is inside: with two workers the
// second comes (the other worker ticks the source and takes the next set), so the calls
// overlapped; had they not, the wait would have run out and counted a timeout.
TEST(Pool, CallsOfAReentrantNodeOverlapOnTwoWorkers) {
  auto p = load(pool_graph(2, source(20) + R"(,
    {"id": "r", "type": "test_reentrant", "inputs": {"image": "src.image"}, "params": {"meet": 2}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "r.image"}})"));
  Collector seen;
  p->tap("r.image", seen.fn());
  auto r = p->run();
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(metric(r, "r", "met"), true);
  EXPECT_EQ(metric(r, "r", "timeouts"), 0);
  EXPECT_EQ(metric(r, "r", "max_concurrent"), 2);  // no more calls at once than workers
  EXPECT_EQ(metric(r, "r", "calls"), 20);
  EXPECT_EQ(seen.seqs(), seqs_to(20));
  EXPECT_EQ(r.find("out")->calls, 20u);
}

// One worker: even a reentrant node runs one call at a time.
TEST(Pool, CallsOfAReentrantNodeDoNotOverlapOnOneWorker) {
  auto p = load(pool_graph(1, source(50) + R"(,
    {"id": "r", "type": "test_reentrant", "inputs": {"image": "src.image"}, "params": {"micros": 200}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "r.image"}})"));
  auto r = p->run();
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(metric(r, "r", "max_concurrent"), 1);
  EXPECT_EQ(metric(r, "r", "calls"), 50);
  EXPECT_EQ(r.find("out")->calls, 50u);
}

// The other executors never overlap a node's calls, reentrant or not: the declaration only
// permits.
TEST(Pool, OtherExecutorsRunAReentrantNodeOneCallAtATime) {
  for (const char* kind : {"sequential", "pipelined"}) {
    auto p = load(std::string(R"({"executor": {"kind": ")") + kind + R"("}, "nodes": [)" +
                  source(50) + R"(,
      {"id": "r", "type": "test_reentrant", "inputs": {"image": "src.image"}, "params": {"micros": 200}},
      {"id": "out", "type": "test_sink", "inputs": {"image": "r.image"}}]})");
    auto r = p->run();
    ASSERT_TRUE(r.ok) << kind << ": " << r.error;
    EXPECT_EQ(metric(r, "r", "max_concurrent"), 1) << kind;
    EXPECT_EQ(metric(r, "r", "calls"), 50) << kind;
  }
}

// Every call of even seq waits until the call after it has finished, so the calls finish
// 1, 0, 3, 2, ...: the node's outputs still leave in the order its sets were taken, the tap
// and the sink (which fails on a step back) see 0, 1, 2, ..., and nothing is lost.
TEST(Pool, OutputsOfAReentrantNodeLeaveInOrderWhenItsCallsFinishOutOfOrder) {
  auto p = load(pool_graph(2, source(40) + R"(,
    {"id": "r", "type": "test_reentrant", "inputs": {"image": "src.image"}, "params": {"hold_even": true}},
    {"id": "p", "type": "test_pass", "inputs": {"image": "r.image"}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "p.image"}})"));
  Collector from_r, at_end;
  p->tap("r.image", from_r.fn());
  p->tap("p.image", at_end.fn());
  auto r = p->run();
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(metric(r, "r", "timeouts"), 0);
  EXPECT_EQ(metric(r, "r", "reordered"), 20);  // every even call finished after the next one
  EXPECT_EQ(from_r.seqs(), seqs_to(40));
  EXPECT_EQ(at_end.seqs(), seqs_to(40));
  EXPECT_EQ(r.find("r")->packets_out, 40u);
  EXPECT_EQ(r.find("out")->calls, 40u);
  EXPECT_EQ(r.find("out")->inputs[0].dropped, 0u);
}

TEST(Pool, ThreadsMustBeAnIntegerOfOneOrMore) {
  for (const char* bad : {"0", "-1", "1.5", "\"two\""}) {
    EXPECT_THAT(graph_error(std::string(R"({"executor": {"kind": "pool", "threads": )") + bad +
                            R"(}, "nodes": []})"),
                HasSubstr(std::string("/executor/threads: expected an integer from 1 to 1024 "
                                      "(pool workers), got ") +
                          bad))
        << bad;
  }
  const std::string chain = pool_graph(0, source(10));
  EXPECT_EQ(graph_error(chain, {"executor.threads=0"}),
            "--set 'executor.threads=0': expected an integer from 1 to 1024 (pool workers), got 0");
  EXPECT_EQ(graph_error(chain, {"executor.threads=two"}),
            "--set 'executor.threads=two': expected an integer from 1 to 1024 (pool workers), got "
            "\"two\"");
  EXPECT_EQ(graph_error(chain, {"executor.threads=3"}), "");
}

// --set executor.threads=3 gives three workers: the first three calls of the reentrant node
// are inside at once (with fewer workers they could not be, and their waits would run out).
TEST(Pool, SetThreadsGivesThatManyWorkers) {
  auto g = kestrel::test::parse(pool_graph(0, source(10)));
  kestrel::apply_sets(g, {"executor.kind=pool", "executor.threads=3"});
  EXPECT_EQ(g.executor.kind, "pool");
  EXPECT_EQ(g.executor.threads, 3u);

  auto p = load(pool_graph(0, source(30) + R"(,
    {"id": "r", "type": "test_reentrant", "inputs": {"image": "src.image"}, "params": {"meet": 3}})"),
                {"executor.threads=3"});
  auto r = p->run();
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(metric(r, "r", "met"), true);
  EXPECT_EQ(metric(r, "r", "timeouts"), 0);
  EXPECT_EQ(metric(r, "r", "max_concurrent"), 3);
  EXPECT_EQ(metric(r, "r", "calls"), 30);

  auto c = kestrel::test::run_command(std::string(KESTREL_RUNNER) + " run " + KESTREL_SOURCE_DIR +
                                      "/tests/graphs/chain.json --log-level warn --set "
                                      "executor.kind=pool --set executor.threads=3");
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_THAT(c.out, HasSubstr("executor pool"));
}

// Without executor.threads there is a worker for every core this process may use: that many
// calls of the reentrant node are inside at once.
TEST(Pool, DefaultThreadsAreTheCoresThisProcessMayUse) {
  cpu_set_t set;
  CPU_ZERO(&set);
  ASSERT_EQ(sched_getaffinity(0, sizeof set, &set), 0);
  const int cores = CPU_COUNT(&set);
  auto p = load(pool_graph(0, source(2 * cores + 10) + R"(,
    {"id": "r", "type": "test_reentrant", "inputs": {"image": "src.image"}, "params": {"meet": )" +
                                  std::to_string(cores) + "}}"));
  auto r = p->run();
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(metric(r, "r", "met"), true) << cores << " cores";
  EXPECT_EQ(metric(r, "r", "timeouts"), 0);
  EXPECT_EQ(metric(r, "r", "max_concurrent"), cores);
}

// With executor.cpus the default is a worker for each core listed: pinned to one core, the pool
// runs one call at a time, and a reentrant node that waits for two calls at once times out.
TEST(Pool, DefaultThreadsAreTheCpusListed) {
  cpu_set_t set;
  CPU_ZERO(&set);
  ASSERT_EQ(sched_getaffinity(0, sizeof set, &set), 0);
  int cpu = 0;
  while (!CPU_ISSET(cpu, &set)) ++cpu;
  auto p = load(pool_graph(0, source(6) + R"(,
    {"id": "r", "type": "test_reentrant", "inputs": {"image": "src.image"},
     "params": {"meet": 2, "wait_s": 0.05}})",
                           R"(, "cpus": [)" + std::to_string(cpu) + "]"));
  auto r = p->run();
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(metric(r, "r", "max_concurrent"), 1);
  EXPECT_EQ(metric(r, "r", "met"), false);
  EXPECT_EQ(metric(r, "r", "calls"), 6);
}

// 25 frames at 50 fps through trivial nodes on two workers: half a second in which there is
// next to nothing to do. Workers that slept between frames used a small part of one core;
// spinning ones would have used up to two.
TEST(Pool, IdleWorkersSleepInAPacedRun) {
  auto p = load(pool_graph(2, source(25) + R"(,
    {"id": "p1", "type": "test_pass", "inputs": {"image": "src.image"}},
    {"id": "p2", "type": "test_pass", "inputs": {"image": "p1.image"}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "p2.image"}})",
                           R"(, "max_fps": 50)"));
  auto r = p->run();
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(r.find("out")->calls, 25u);
  EXPECT_GE(r.wall_ns, 24 * 20'000'000);  // paced: 20 ms a tick
  const auto& run = r.process.run;
  ASSERT_GT(run.wall_s, 0.0);
  EXPECT_LT(run.cpu_s, 0.25 * run.wall_s)
      << "run phase: " << run.cpu_s << " s CPU in " << run.wall_s << " s";
}

}  // namespace
