// Both executors, the same expectations: order, header propagation, matching, policies,
// back edges, errors, limits and stop requests. Also run under ThreadSanitizer in CI.
#include <gtest/gtest.h>
#include <pthread.h>
#include <sched.h>
#include <sys/resource.h>

#include <algorithm>
#include <atomic>
#include <condition_variable>
#include <cstdio>
#include <fstream>
#include <mutex>
#include <opencv2/core/utility.hpp>
#include <set>
#include <thread>

#include "../plugins/testnodes/test_value.hpp"
#include "test_util.hpp"

using kestrel::test::Collector;
using kestrel::test::load;
using testing::HasSubstr;

namespace {

class Executors : public testing::TestWithParam<std::string> {
 protected:
  kestrel::RunOptions opts() const {
    kestrel::RunOptions o;
    o.executor = GetParam();
    return o;
  }
};

std::vector<std::int64_t> values(Collector& c) {
  std::lock_guard lock(c.mu);
  std::vector<std::int64_t> v;
  for (const auto& p : c.packets) v.push_back(p.as<kestrel_test::Value>()->v);
  return v;
}

const char* kChain = R"({"nodes": [
  {"id": "src", "type": "test_counter", "params": {"count": 200}},
  {"id": "p1", "type": "test_pass", "inputs": {"image": "src.image"}},
  {"id": "p2", "type": "test_pass", "inputs": {"image": "p1.image"}},
  {"id": "out", "type": "test_sink", "inputs": {"image": "p2.image"}}]})";

TEST_P(Executors, ChainDeliversEveryPacketInOrderWithItsHeader) {
  auto p = load(kChain);
  Collector at_src, at_end;
  p->tap("src.image", at_src.fn());
  p->tap("p2.image", at_end.fn());
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(r.executor, GetParam());
  std::vector<std::uint64_t> expected(200);
  for (std::uint64_t i = 0; i < 200; ++i) expected[i] = i;
  EXPECT_EQ(at_end.seqs(), expected);
  ASSERT_EQ(at_src.packets.size(), 200u);
  for (std::size_t i = 0; i < 200; ++i) {
    EXPECT_EQ(at_end.packets[i].header.capture_ns, at_src.packets[i].header.capture_ns);
    EXPECT_EQ(at_end.packets[i].payload.get(),
              at_src.packets[0].payload.get());  // shared, not copied
  }
  EXPECT_EQ(r.find("src")->calls, 201u);  // the last tick says end of stream
  EXPECT_EQ(r.find("p1")->calls, 200u);
  EXPECT_EQ(r.find("out")->calls, 200u);
  EXPECT_EQ(r.find("out")->inputs[0].received, 200u);
  EXPECT_EQ(r.find("out")->inputs[0].dropped, 0u);
  EXPECT_EQ(r.find("p2")->packets_out, 200u);
  EXPECT_EQ(r.find("p2")->wall_ns.count(), 200u);
}

// A paced source stops at --duration: no tick is due at or after the end. At 20 fps for
// 0.23 s the ticks are due at 0, 50, ..., 200 ms: five at most (fewer on a loaded machine,
// where a late tick restarts the schedule), never a sixth at 250 ms.
TEST_P(Executors, PacedDurationTicksNothingPastTheEnd) {
  auto p = load(R"({"executor": {"max_fps": 20}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 0, "width": 4, "height": 4}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "src.image"}}]})");
  Collector ticks;
  p->tap("src.image", ticks.fn());
  kestrel::RunOptions o = opts();
  o.duration_s = 0.23;
  auto r = p->run(o);
  ASSERT_TRUE(r.ok) << r.error;
  // Ticks are due at 0, 50, 100, 150 and 200 ms, at least a period apart (a late one
  // restarts the schedule later, never sooner): five at most fall within 230 ms, and a sixth
  // would be one due past the end. Their captures are not bounded by the end: a tick due at
  // 200 ms runs even where a loaded machine wakes its thread after 230 ms.
  EXPECT_GE(ticks.packets.size(), 1u);
  EXPECT_LE(ticks.packets.size(), 5u);
}

TEST_P(Executors, MultiInputSetsMatchBySequenceNumber) {
  auto p = load(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 50}},
    {"id": "x2", "type": "test_scale", "inputs": {"value": "src.value"}, "params": {"factor": 2}},
    {"id": "x3", "type": "test_scale", "inputs": {"value": "src.value"}, "params": {"factor": 3}},
    {"id": "add", "type": "test_add", "inputs": {"a": "x2.value", "b": "x3.value"}}]})");
  Collector sums;
  p->tap("add.sum", sums.fn());
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  auto v = values(sums);
  ASSERT_EQ(v.size(), 50u);
  for (std::size_t i = 0; i < v.size(); ++i) EXPECT_EQ(v[i], 5 * std::int64_t(i));
  EXPECT_EQ(sums.seqs().back(), 49u);
}

TEST_P(Executors, UnmatchedPacketsAreDroppedAndCounted) {
  // Two sources of different lengths: the 5 values of `long` past the end of `short` never
  // find a partner, and are counted as dropped on input `a`.
  auto p = load(R"({"nodes": [
    {"id": "long", "type": "test_counter", "params": {"count": 10}},
    {"id": "short", "type": "test_counter", "params": {"count": 5}},
    {"id": "add", "type": "test_add", "inputs": {"a": "long.value", "b": "short.value"}}]})");
  Collector sums;
  p->tap("add.sum", sums.fn());
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(values(sums), (std::vector<std::int64_t>{0, 2, 4, 6, 8}));
  EXPECT_EQ(r.find("add")->inputs[0].dropped, 5u);
  EXPECT_EQ(r.find("add")->inputs[1].dropped, 0u);
}

TEST_P(Executors, SkipOnErrorLosesOnlyTheFailedSets) {
  auto p = load(R"({"executor": {"on_error": "skip"}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 10}},
    {"id": "boom", "type": "test_throw", "inputs": {"image": "src.image"}, "params": {"every": 2}}]})");
  Collector out;
  p->tap("boom.image", out.fn());
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(out.seqs(), (std::vector<std::uint64_t>{0, 2, 4, 6, 8}));  // calls 2, 4, ... threw
  EXPECT_EQ(r.find("boom")->errors, 5u);
}

TEST_P(Executors, LatestInputTakesNewestValue) {
  // bias is sync latest: in the sequential executor it is always this tick's value, as the
  // bias branch runs before add in topological order.
  auto p = load(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 20}},
    {"id": "bias", "type": "test_scale", "inputs": {"value": "src.value"}, "params": {"factor": 100}},
    {"id": "add", "type": "test_add", "inputs": {"a": "src.value", "b": "src.value", "bias": "bias.value"}}]})");
  Collector sums;
  p->tap("add.sum", sums.fn());
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  auto v = values(sums);
  ASSERT_EQ(v.size(), 20u);
  for (std::size_t i = 0; i < v.size(); ++i) {
    std::int64_t s = 2 * std::int64_t(i);
    if (GetParam() == "sequential") {
      EXPECT_EQ(v[i], s + 100 * std::int64_t(i));
    } else {  // whatever bias value is newest when the set forms, possibly a later tick's
      std::int64_t bias = v[i] - s;
      EXPECT_TRUE(bias % 100 == 0 && bias / 100 >= 0 && bias / 100 < 20) << bias;
    }
  }
}

// A blocking queue in front of a slow consumer: nothing is lost, and the report says how deep
// it got (the pipelined source runs ahead until the queue is full; the sequential executor
// never holds more than the tick's one packet).
TEST_P(Executors, BlockingQueueFillsToCapacityAndLosesNothing) {
  auto p = load(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 30}},
    {"id": "slow", "type": "test_slow", "params": {"micros": 1000},
     "inputs": {"image": {"from": "src.image", "queue": 4}}}]})");
  Collector seen;
  p->tap("slow.image", seen.fn());
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  const auto& in = r.find("slow")->inputs[0];
  EXPECT_EQ(r.find("slow")->calls, 30u);
  EXPECT_EQ(in.received, 30u);
  EXPECT_EQ(in.dropped, 0u);
  EXPECT_EQ(in.max_depth, GetParam() == "sequential" ? 1u : 4u);
  EXPECT_EQ(seen.seqs().size(), 30u);
}

// Context::queued(): the sets known to wait behind a call. Nothing waits under the sequential
// executor; under the others a slow consumer's queue fills (up to its capacity, less the set
// it took), and the last set of the stream has nothing behind it.
TEST_P(Executors, QueuedCountsTheSetsWaitingBehindTheCall) {
  auto p = load(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 30}},
    {"id": "slow", "type": "test_slow", "params": {"micros": 1000},
     "inputs": {"image": {"from": "src.image", "queue": 4}}}]})");
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  const auto& m = r.find("slow")->metrics;
  EXPECT_EQ(m.at("queued_last"), 0);
  if (GetParam() == "sequential") {
    EXPECT_EQ(m.at("queued_max"), 0);
  } else {
    EXPECT_GE(m.at("queued_max").get<int>(), 1);
    EXPECT_LE(m.at("queued_max").get<int>(), 3);
  }
}

TEST_P(Executors, LatestPolicyDropsOldestUnderASlowConsumer) {
  auto p = load(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 40}},
    {"id": "slow", "type": "test_slow", "params": {"micros": 2000},
     "inputs": {"image": {"from": "src.image", "queue": 1, "policy": "latest"}}}]})");
  Collector seen;
  p->tap("slow.image", seen.fn());
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  const auto& in = r.find("slow")->inputs[0];
  EXPECT_EQ(r.find("slow")->calls + in.dropped, 40u);  // nothing lost without being counted
  EXPECT_LE(in.max_depth, 1u);
  auto s = seen.seqs();
  ASSERT_FALSE(s.empty());
  EXPECT_EQ(s.back(), 39u);  // the newest always survives
  if (GetParam() == "sequential") {
    EXPECT_EQ(in.dropped, 0u);  // each tick runs to the end: the queue never overflows
  } else {
    EXPECT_GT(in.dropped, 0u);
  }
}

TEST_P(Executors, BackEdgeClosesTheLoop) {
  auto p = load(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 30},
     "inputs": {"feedback": {"from": "inc.value", "back_edge": true}}},
    {"id": "inc", "type": "test_scale", "inputs": {"value": "src.value"}, "params": {"offset": 1}}]})");
  Collector v;
  p->tap("src.value", v.fn());
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  auto got = values(v);
  ASSERT_EQ(got.size(), 30u);
  if (GetParam() == "sequential") {
    // v[n] = n + (v[n-1] + 1): the feedback of tick n-1 is seen at tick n.
    std::int64_t prev = 0;
    for (std::size_t n = 1; n < got.size(); ++n) {
      EXPECT_EQ(got[n], std::int64_t(n) + prev + 1);
      prev = got[n];
    }
  } else {
    for (std::size_t n = 1; n < got.size(); ++n) EXPECT_GE(got[n], got[n - 1]);
  }
  EXPECT_EQ(r.find("src")->inputs[0].received + r.find("src")->inputs[0].dropped,
            r.find("inc")->packets_out);
}

TEST_P(Executors, ErrorStopsTheRunNamingTheNode) {
  auto p = load(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 0}},
    {"id": "boom", "type": "test_throw", "inputs": {"image": "src.image"}, "params": {"every": 5, "message": "bad frame"}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "boom.image"}}]})");
  auto r = p->run(opts());
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.error, "node 'boom' (type 'test_throw') failed in process at seq 4: bad frame");
  EXPECT_EQ(r.find("boom")->errors, 1u);
  EXPECT_EQ(r.find("out")->calls, 4u);
  EXPECT_FALSE(r.stopped);
}

TEST_P(Executors, SkipDropsTheSetAndGoesOn) {
  auto p = load(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 20}},
    {"id": "boom", "type": "test_throw", "on_error": "skip", "inputs": {"image": "src.image"}, "params": {"every": 5}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "boom.image"}}]})");
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(r.find("boom")->errors, 4u);
  EXPECT_EQ(r.find("out")->calls, 16u);
}

TEST_P(Executors, StartFailureRunsNothing) {
  auto p = load(R"({"nodes": [
    {"id": "src", "type": "test_counter"},
    {"id": "boom", "type": "test_throw", "inputs": {"image": "src.image"}, "params": {"stage": "start", "message": "no camera"}}]})");
  auto r = p->run(opts());
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.error, "node 'boom' (type 'test_throw') failed to start: no camera");
  EXPECT_EQ(r.find("src")->calls, 0u);
}

TEST_P(Executors, FramesLimitAndPacing) {
  auto p = load(R"({"executor": {"max_fps": 100}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 0}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "src.image"}}]})");
  auto o = opts();
  o.frames = 10;
  auto r = p->run(o);
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(r.find("out")->calls, 10u);
  EXPECT_GE(r.wall_ns, 90'000'000);  // 10 ticks 10 ms apart: the source slept, it did not spin
}

// A paced chain with its workers anticipating each packet (the default where the paced
// workers are no more than the cores) and without: the same packets, in order, either way;
// and a source that stops mid-period still ends the run.
TEST_P(Executors, PacedChainDeliversEverythingWithAndWithoutAnticipation) {
  for (const char* anticipate : {"50", "0"}) {
    auto p = load(std::string(R"({"executor": {"max_fps": 500, "anticipate_us": )") + anticipate +
                  R"(}, "nodes": [
      {"id": "src", "type": "test_counter", "params": {"count": 40}},
      {"id": "p1", "type": "test_pass", "inputs": {"image": "src.image"}}]})");
    Collector seen;
    p->tap("p1.image", seen.fn());
    auto r = p->run(opts());
    ASSERT_TRUE(r.ok) << r.error;
    auto s = seen.seqs();
    ASSERT_EQ(s.size(), 40u) << anticipate;
    for (std::size_t i = 0; i < s.size(); ++i) EXPECT_EQ(s[i], i) << anticipate;
    EXPECT_GE(r.wall_ns, 39 * 2'000'000) << anticipate;  // paced: 2 ms a tick
  }
}

TEST_P(Executors, StopRequestDrainsWithoutLoss) {
  auto p = load(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 0}},
    {"id": "p1", "type": "test_pass", "inputs": {"image": "src.image"}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "p1.image"}}]})");
  std::atomic<int> seen{0};
  auto* pipeline = p.get();
  p->tap("src.image", [&](const kestrel::Packet&) {
    if (++seen == 500) pipeline->request_stop();
  });
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_TRUE(r.stopped);
  EXPECT_GE(seen.load(), 500);
  EXPECT_EQ(r.find("out")->calls, std::uint64_t(seen.load()));  // block policy: all drained
}

TEST_P(Executors, ConfigureFailureNamesNodeBeforeAnythingRuns) {
  try {
    load(R"({"nodes": [
      {"id": "src", "type": "test_counter"},
      {"id": "boom", "type": "test_throw", "inputs": {"image": "src.image"}, "params": {"stage": "configure", "message": "no model"}}]})");
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_EQ(e.code(), kestrel::ErrorCode::kGraph);  // bad input: exit status 2
    EXPECT_THAT(std::string(e.what()),
                HasSubstr("/nodes/1/params: node 'boom' (type 'test_throw') failed to configure: "
                          "no model"));
  }
}

TEST_P(Executors, SinkWritesItsLogOnStop) {
  std::string log = testing::TempDir() + "kestrel_seq_" + GetParam() + ".txt";
  auto p = load(std::string(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 3}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "src.image"}, "params": {"log": ")") +
                log + "\"}}]}");
  ASSERT_TRUE(p->run(opts()).ok);
  std::ifstream in(log);
  std::string all((std::istreambuf_iterator<char>(in)), {});
  EXPECT_EQ(all, "0\n1\n2\n");
}

TEST_P(Executors, ThrowingTapStopsTheRunNamingIt) {
  auto p = load(kChain);
  p->tap("p1.image", [](const kestrel::Packet& pk) {
    if (pk.header.seq == 10) throw std::runtime_error("disk full");
  });
  auto r = p->run(opts());
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(r.error, "a tap on node 'p1' threw: disk full");
  EXPECT_LT(r.find("src")->calls, 200u);
}

// Two unpaced sources into a join: they take turns (the sequential executor used to run the
// first to its end while its packets piled up in the join's queue), and no queue holds more
// than its capacity.
TEST_P(Executors, UnpacedSourcesIntoAJoinTakeTurnsWithinCapacity) {
  auto p = load(R"({"nodes": [
    {"id": "a", "type": "test_counter", "params": {"count": 300}},
    {"id": "b", "type": "test_counter", "params": {"count": 300}},
    {"id": "add", "type": "test_add", "inputs": {"a": {"from": "a.value", "queue": 16}, "b": "b.value"}}]})");
  std::mutex mu;
  std::vector<char> ticks;
  auto note = [&](char who) {
    return [&, who](const kestrel::Packet&) {
      std::lock_guard lock(mu);
      ticks.push_back(who);
    };
  };
  p->tap("a.value", note('a'));
  p->tap("b.value", note('b'));
  Collector sums;
  p->tap("add.sum", sums.fn());
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  auto v = values(sums);
  ASSERT_EQ(v.size(), 300u);
  for (std::size_t i = 0; i < v.size(); ++i) EXPECT_EQ(v[i], 2 * std::int64_t(i));
  const auto& in = r.find("add")->inputs;
  EXPECT_LE(in[0].max_depth, 16u);
  EXPECT_LE(in[1].max_depth, 16u);
  EXPECT_EQ(in[0].dropped + in[1].dropped, 0u);
  ASSERT_EQ(ticks.size(), 600u);
  if (GetParam() == "sequential") {  // strictly in turn: a b a b ...
    for (std::size_t i = 0; i < ticks.size(); ++i) ASSERT_EQ(ticks[i], i % 2 ? 'b' : 'a') << i;
    EXPECT_EQ(in[0].max_depth, 1u);
  }
}

// A join whose other input gets one packet in ten: the block queue in front of it fills, and
// then its source is held back (it does not tick) until the join takes again; nothing is
// lost without being counted and every match is found.
TEST_P(Executors, FullBlockQueueHoldsItsSourceBack) {
  auto p = load(R"({"nodes": [
    {"id": "a", "type": "test_counter", "params": {"count": 100}},
    {"id": "b", "type": "test_counter", "params": {"count": 100}},
    {"id": "gate", "type": "test_gate", "inputs": {"value": "b.value"}, "params": {"every": 10}},
    {"id": "add", "type": "test_add", "inputs": {"a": {"from": "a.value", "queue": 4}, "b": "gate.value"}}]})");
  std::atomic<std::int64_t> a_ahead_max{0};
  std::atomic<std::int64_t> last_b{-1};
  p->tap("b.value", [&](const kestrel::Packet& pk) { last_b = std::int64_t(pk.header.seq); });
  p->tap("a.value", [&](const kestrel::Packet& pk) {
    std::int64_t ahead = std::int64_t(pk.header.seq) - last_b.load();
    if (ahead > a_ahead_max) a_ahead_max = ahead;
  });
  Collector sums;
  p->tap("add.sum", sums.fn());
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  std::vector<std::int64_t> expected;
  for (std::int64_t s = 0; s < 100; s += 10) expected.push_back(2 * s);
  EXPECT_EQ(values(sums), expected);
  const auto& in = r.find("add")->inputs;
  EXPECT_LE(in[0].max_depth, 4u);
  EXPECT_EQ(r.find("add")->calls, 10u);
  EXPECT_EQ(in[0].dropped, 90u);  // each packet of a matched or counted, once
  EXPECT_EQ(in[1].received, 10u);
  EXPECT_EQ(in[1].dropped, 0u);
  if (GetParam() == "sequential") {
    // One staged and four queued, then a waits while b ticks alone up to its next match:
    // it never ticks more than one ahead of b.
    EXPECT_EQ(in[0].max_depth, 4u);
    EXPECT_EQ(a_ahead_max.load(), 1);
  }
}

// Two joins, each waiting on a branch that never emits, with their other inputs' queues full:
// no node can ever take from them. The pipelined executor would wait forever (as it would on
// any such graph); the sequential and pool ones end the run with an error naming the queues.
TEST_P(Executors, EverySourceHeldBackIsAnErrorNamingTheQueues) {
  if (GetParam() == "pipelined") GTEST_SKIP() << "the pipelined executor waits on such a graph";
  auto p = load(R"({"nodes": [
    {"id": "a", "type": "test_counter", "params": {"count": 1000}},
    {"id": "b", "type": "test_counter", "params": {"count": 1000}},
    {"id": "none_a", "type": "test_gate", "inputs": {"value": "a.value"}, "params": {"every": 0}},
    {"id": "none_b", "type": "test_gate", "inputs": {"value": "b.value"}, "params": {"every": 0}},
    {"id": "j1", "type": "test_add", "inputs": {"a": {"from": "a.value", "queue": 4}, "b": "none_b.value"}},
    {"id": "j2", "type": "test_add", "inputs": {"a": "none_a.value", "b": {"from": "b.value", "queue": 4}}}]})");
  auto r = p->run(opts());
  EXPECT_FALSE(r.ok);
  EXPECT_EQ(
      r.error,
      GetParam() +
          " executor: every source is held back by a full block queue that no node "
          "can take from: 'j1.a' (4 queued), 'j2.b' (4 queued); each consumer waits for a "
          "matching packet on another input that cannot come (a larger queue or policy latest "
          "on that input lets the run go on)");
  // 1 staged and 4 queued, then held back (the pool may stage a's first packet in j1 or not)
  EXPECT_EQ(r.find("a")->calls, 5u);
  EXPECT_EQ(r.find("b")->calls, 5u);
  EXPECT_EQ(r.find("j1")->calls, 0u);
  EXPECT_EQ(r.find("j1")->inputs[0].dropped, 5u);  // all of a's, counted
}

// A second stop request (request_abort, a second SIGINT) while the run drains: the nodes stop
// taking sets, what is queued is dropped and counted, and every node is still stopped.
TEST_P(Executors, AbortWhileDrainingDropsWhatIsQueuedAndStopsEveryNode) {
  std::string log = testing::TempDir() + "kestrel_abort_" + GetParam() + ".txt";
  std::remove(log.c_str());
  auto p = load(std::string(R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 0, "width": 8, "height": 8}},
    {"id": "slow", "type": "test_slow", "params": {"micros": 5000},
     "inputs": {"image": {"from": "src.image", "queue": 32}}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "slow.image"}, "params": {"log": ")") +
                log + "\"}}]}");
  auto* pipeline = p.get();
  std::atomic<bool> stop_sent{false}, abort_sent{false};
  std::atomic<std::uint64_t> emitted{0};
  p->tap("src.image", [&](const kestrel::Packet& pk) {
    ++emitted;
    if (pk.header.seq == 40) {
      stop_sent = true;
      pipeline->request_stop();
    }
  });
  p->tap("slow.image", [&](const kestrel::Packet&) {
    if (stop_sent && !abort_sent.exchange(true)) pipeline->request_abort();
  });
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_TRUE(r.stopped);
  EXPECT_TRUE(r.aborted);
  const auto* slow = r.find("slow");
  const auto* out = r.find("out");
  EXPECT_EQ(slow->calls + slow->inputs[0].dropped, emitted.load());
  EXPECT_EQ(out->calls + out->inputs[0].dropped, slow->packets_out);
  // The packet slow emitted as the abort came was not processed.
  EXPECT_LT(out->calls, slow->packets_out);
  if (GetParam() == "pipelined") {
    EXPECT_GT(slow->inputs[0].dropped, 0u);  // the full queue was not drained
  }
  std::ifstream in(log);  // out was stopped: its stop writes the log
  ASSERT_TRUE(in) << log;
  std::size_t lines = 0;
  for (std::string line; std::getline(in, line);) ++lines;
  EXPECT_EQ(lines, out->calls);
}

// The process's address space ends a few thread stacks from where it is: a worker thread
// that cannot be created (EAGAIN, as under `ulimit -v`) is a run error naming the node, not
// std::terminate, and the threads already started are stopped and joined.
TEST(Pipelined, WorkerThatCannotStartIsARunError) {
#if defined(KESTREL_SANITIZED)
  GTEST_SKIP() << "sanitizers map their own memory for every thread: under an address-space "
                  "limit they abort before the executor sees pthread_create fail";
#endif
  GTEST_FLAG_SET(death_test_style, "threadsafe");
  std::string g = R"({"executor": {"kind": "pipelined"}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 0, "width": 8, "height": 8}})";
  std::string prev = "src";
  for (int i = 0; i < 200; ++i) {  // 200 stacks of 2-8 MB: far beyond the limit
    std::string id = "p" + std::to_string(i);
    g += R"(, {"id": ")" + id + R"(", "type": "test_pass", "inputs": {"image": ")" + prev +
         R"(.image"}})";
    prev = id;
  }
  std::string log = testing::TempDir() + "kestrel_no_thread.txt";
  g += R"(, {"id": "out", "type": "test_sink", "inputs": {"image": ")" + prev +
       R"(.image"}, "params": {"log": ")" + log + R"("}}]})";
  auto p = load(g);
  auto run_without_room = [&] {
    std::ifstream status("/proc/self/status");
    std::uint64_t vm_kb = 0;
    for (std::string line; std::getline(status, line);) {
      if (line.rfind("VmSize:", 0) == 0) vm_kb = std::stoull(line.substr(7));
    }
    rlimit lim{(vm_kb + 40 * 1024) * 1024, RLIM_INFINITY};  // room for a few stacks
    setrlimit(RLIMIT_AS, &lim);
    std::remove(log.c_str());
    auto r = p->run();
    bool stopped = std::ifstream(log).good();  // out's stop writes its log
    std::fprintf(stderr, "ok=%d stopped=%d error=%s\n", r.ok, stopped, r.error.c_str());
    std::exit(0);
  };
  EXPECT_EXIT(
      run_without_room(), testing::ExitedWithCode(0),
      "ok=0 stopped=1 error=cannot start worker thread for node '(src|p[0-9]+|out)' \\(type "
      "'test_[a-z]+'\\): Resource temporarily unavailable");
}

// The cores a thread may run on, ascending.
std::vector<int> cpus_of(pthread_t thread) {
  cpu_set_t set;
  CPU_ZERO(&set);
  EXPECT_EQ(pthread_getaffinity_np(thread, sizeof set, &set), 0);
  std::vector<int> cpus;
  for (int c = 0; c < CPU_SETSIZE; ++c) {
    if (CPU_ISSET(c, &set)) cpus.push_back(c);
  }
  return cpus;
}

// executor.cpus pins every thread of the run to the cores listed: the nodes' threads (the
// caller's, the workers the executor starts) run on the one core given, and the caller has its
// own cores back after the run.
TEST_P(Executors, CpusPinTheThreadsOfTheRunAndTheCallerGetsItsCoresBack) {
  const std::vector<int> before = cpus_of(pthread_self());
  if (before.size() < 2) GTEST_SKIP() << "one cpu: a pin to it changes nothing";
  const int cpu = before.back();
  auto p = load(kChain, {"executor.cpus=[" + std::to_string(cpu) + "]"});
  std::mutex mu;
  std::set<std::vector<int>> seen;  // on the threads that ran src, p1 and p2
  for (const char* port : {"src.image", "p1.image", "p2.image"}) {
    p->tap(port, [&](const kestrel::Packet&) {
      std::vector<int> mine = cpus_of(pthread_self());
      std::lock_guard lock(mu);
      seen.insert(std::move(mine));
    });
  }
  auto r = p->run(opts());
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(seen, (std::set<std::vector<int>>{{cpu}}));
  EXPECT_EQ(cpus_of(pthread_self()), before);
}

// A thread the process ran before the run (a library's, an embedder's) is pinned too while the
// graph runs, and gets its cores back after it.
TEST(Pipeline, CpusPinAThreadThatWasRunningBeforeTheRunUntilItEnds) {
  const std::vector<int> before = cpus_of(pthread_self());
  if (before.size() < 2) GTEST_SKIP() << "one cpu: a pin to it changes nothing";
  const int cpu = before.front();
  std::mutex mu;
  std::condition_variable cv;
  bool done = false;
  std::thread bystander([&] {
    std::unique_lock lock(mu);
    cv.wait(lock, [&] { return done; });
  });
  const pthread_t handle = bystander.native_handle();
  // Ended and joined before any check, so that a failing one leaves no thread behind.
  auto end_bystander = [&] {
    {
      std::lock_guard lock(mu);
      done = true;
    }
    cv.notify_one();
    bystander.join();
  };
  std::vector<int> during, after;
  kestrel::RunResult r;
  try {
    auto p = load(kChain, {"executor.cpus=[" + std::to_string(cpu) + "]"});
    p->tap("p2.image", [&](const kestrel::Packet&) {
      if (during.empty()) during = cpus_of(handle);
    });
    r = p->run();
    after = cpus_of(handle);
  } catch (...) {
    end_bystander();
    throw;
  }
  end_bystander();
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_EQ(during, std::vector<int>{cpu});
  EXPECT_EQ(after, before);
}

// Pinned, OpenCV's parallel regions run on no more threads than the cpus listed, and OpenCV
// has its own count back after the run; a lower count the process set stays as it was.
TEST(Pipeline, CpusBoundOpenCvsThreadsForTheRun) {
  const std::vector<int> before = cpus_of(pthread_self());
  if (before.size() < 2) GTEST_SKIP() << "one cpu: a pin to it changes nothing";
  const int threads = cv::getNumThreads();
  struct Case {
    std::string cpus;
    int set, during;
  };
  const std::string one = std::to_string(before.back());
  const std::string two = std::to_string(before[0]) + "," + std::to_string(before[1]);
  for (const Case& c : {Case{one, 4, 1}, Case{two, 4, 2}, Case{two, 1, 1}}) {
    cv::setNumThreads(c.set);
    std::atomic<int> seen{0};
    auto p = load(kChain, {"executor.cpus=[" + c.cpus + "]"});
    p->tap("p1.image", [&](const kestrel::Packet&) { seen = cv::getNumThreads(); });
    auto r = p->run();
    const int after = cv::getNumThreads();
    cv::setNumThreads(threads);
    ASSERT_TRUE(r.ok) << r.error;
    EXPECT_EQ(seen.load(), c.during) << "cpus " << c.cpus << ", " << c.set << " set";
    EXPECT_EQ(after, c.set) << "cpus " << c.cpus;
  }
}

// A cpu the process may not use (taskset, a cgroup cpuset, a smaller board) fails the run
// before any node starts, naming the cpu and the ones it may use; nothing stays pinned.
TEST(Pipeline, CpusThisProcessMayNotUseFailTheRunNamingThem) {
  const std::vector<int> before = cpus_of(pthread_self());
  int missing = 1023;
  while (missing > 0 && std::find(before.begin(), before.end(), missing) != before.end()) --missing;
  ASSERT_EQ(std::find(before.begin(), before.end(), missing), before.end())
      << "this process may use every cpu";
  auto p = load(
      R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 3}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "src.image"}}]})",
      {"executor.cpus=[" + std::to_string(before.front()) + "," + std::to_string(missing) + "]"});
  try {
    p->run();
    FAIL() << "the run went ahead";
  } catch (const kestrel::Error& e) {
    EXPECT_EQ(e.code(), kestrel::ErrorCode::kGraph);
    EXPECT_THAT(e.what(), HasSubstr(": executor.cpus: cpu " + std::to_string(missing) +
                                    " is not one this process may run on (its thread may use "));
  }
  EXPECT_EQ(cpus_of(pthread_self()), before);
  // From the command line, with the file and the key's place in it.
  const std::string graph = std::string(KESTREL_SOURCE_DIR) + "/tests/graphs/chain.json";
  auto c = kestrel::test::run_command(std::string(KESTREL_RUNNER) + " run " + graph +
                                      " --log-level warn --set 'executor.cpus=[" +
                                      std::to_string(missing) + "]'");
  EXPECT_EQ(c.status, 2) << c.out;
  EXPECT_THAT(c.out, HasSubstr("chain.json:"));
  EXPECT_THAT(c.out, HasSubstr(": executor.cpus: cpu " + std::to_string(missing) + " is not one"));
}

// A run pinned while another pinned one is in place in the process is refused, naming why;
// the first keeps its pin.
TEST(Pipeline, OnePinnedRunAtATimeInAProcess) {
  const std::vector<int> before = cpus_of(pthread_self());
  if (before.size() < 2) GTEST_SKIP() << "one cpu: a pin to it changes nothing";
  const std::string pin = "executor.cpus=[" + std::to_string(before.front()) + "]";
  auto second = load(kChain, {pin});
  std::string refused;
  auto first = load(kChain, {pin});
  first->tap("p2.image", [&](const kestrel::Packet&) {
    if (!refused.empty()) return;
    try {
      second->run();
      refused = "(ran)";
    } catch (const kestrel::Error& e) {
      refused = e.what();
    }
  });
  auto r = first->run();
  ASSERT_TRUE(r.ok) << r.error;
  EXPECT_THAT(refused, HasSubstr("executor.cpus: another graph of this process runs pinned; "
                                 "one pinned run at a time"));
  EXPECT_EQ(cpus_of(pthread_self()), before);
}

TEST(Pipeline, TapOnUnknownPortSuggests) {
  auto p = load(kChain);
  try {
    p->tap("p1.imag", [](const kestrel::Packet&) {});
    FAIL();
  } catch (const kestrel::Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "tap 'p1.imag': node 'p1' has no output 'imag' (did you mean 'image'?)");
  }
  EXPECT_THROW(p->tap("nobody.image", [](const kestrel::Packet&) {}), kestrel::Error);
  EXPECT_TRUE(p->run().ok);
  EXPECT_THROW(p->run(), kestrel::Error);  // a pipeline runs once
}

INSTANTIATE_TEST_SUITE_P(All, Executors, testing::Values("sequential", "pipelined", "pool"),
                         [](const auto& info) { return info.param; });

}  // namespace
