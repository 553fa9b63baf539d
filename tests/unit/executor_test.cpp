// Both executors, the same expectations: order, header propagation, matching, policies,
// back edges, errors, limits and stop requests. Also run under ThreadSanitizer in CI.
#include <gtest/gtest.h>

#include <atomic>
#include <fstream>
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
    EXPECT_EQ(e.code(), kestrel::ErrorCode::kNode);
    EXPECT_THAT(
        std::string(e.what()),
        HasSubstr("/nodes/1: node 'boom' (type 'test_throw') failed to configure: no model"));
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

INSTANTIATE_TEST_SUITE_P(Both, Executors, testing::Values("sequential", "pipelined"),
                         [](const auto& info) { return info.param; });

}  // namespace
