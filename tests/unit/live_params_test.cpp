// Live params: a change is checked as the graph file's value would be, applied between two
// calls of the node (never during one) from its next call on, and recorded; a refused one
// changes nothing. Run under ThreadSanitizer with the executor tests.
#include <atomic>
#include <kestrel/metrics_server.hpp>
#include <thread>

#include "test_util.hpp"
#include "../plugins/testnodes/test_value.hpp"
// After the core's headers (and Eigen): included first, it breaks Eigen's product kernels
// in a build without precompiled headers.
#include <httplib.h>

using kestrel::test::load;
using testing::HasSubstr;

namespace {

// src counts 0..count-1, x2 scales by factor 2; `at` is the seq whose tick changes a param.
std::string chain(const std::string& executor, int count, const std::string& extra = "") {
  return R"({"executor": {"kind": ")" + executor + R"("}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": )" +
         std::to_string(count) + R"(, "width": 4, "height": 4}},
    {"id": "x2", "type": "test_scale", "inputs": {"value": "src.value"},
     "params": {"factor": 2)" +
         extra + R"(}}]})";
}

// The values x2 emitted, by seq.
struct Values {
  std::mutex mu;
  std::map<std::uint64_t, std::int64_t> by_seq;
  kestrel::TapFn fn() {
    return [this](const kestrel::Packet& p) {
      std::lock_guard lock(mu);
      by_seq[p.header.seq] = p.as<kestrel_test::Value>()->v;
    };
  }
};

kestrel::RunOptions no_series() {
  kestrel::RunOptions o;
  o.stats_interval_s = 0;
  return o;
}

class LiveParamsByExecutor : public testing::TestWithParam<std::string> {};

TEST_P(LiveParamsByExecutor, AChangeAppliesFromTheNextCallOn) {
  auto p = load(chain(GetParam(), 30));
  Values out;
  p->tap("x2.value", out.fn());
  // Changed when src emits seq 10, before x2 can see it: every executor applies it to seq 10.
  p->tap("src.value", [&](const kestrel::Packet& pk) {
    if (pk.header.seq != 10) return;
    nlohmann::json done = p->set_param("x2", "factor", 3);
    EXPECT_EQ(done["from"], 2);
    EXPECT_EQ(done["to"], 3);
  });
  kestrel::RunResult r = p->run();
  ASSERT_TRUE(r.ok) << r.error;
  ASSERT_EQ(r.param_changes.size(), 1u);
  const kestrel::ParamChange& c = r.param_changes[0];
  EXPECT_EQ(c.node, "x2");
  EXPECT_EQ(c.param, "factor");
  EXPECT_EQ(c.from, 2);
  EXPECT_EQ(c.to, 3);
  EXPECT_EQ(c.error, "");
  // From x2's next call on: seq 10 where x2 keeps pace with the source (sequential), an
  // earlier one where the source ran ahead of it (its queue holds 16).
  if (GetParam() == "sequential") {
    EXPECT_EQ(c.seq, 10u);
  }
  EXPECT_LE(c.seq, 10u);
  ASSERT_EQ(out.by_seq.size(), 30u);
  for (const auto& [seq, v] : out.by_seq) {
    EXPECT_EQ(v, std::int64_t(seq) * (seq < c.seq ? 2 : 3)) << "seq " << seq;
  }
  EXPECT_EQ(p->live_params()["x2"]["factor"], 3);
  // The last sample holds the value as applied.
  ASSERT_FALSE(r.series.empty());
  EXPECT_EQ(r.series.back().nodes[1].params.at("factor"), 3);
}

TEST_P(LiveParamsByExecutor, ChangesInARowApplyInOrder) {
  auto p = load(chain(GetParam(), 40));
  Values out;
  p->tap("x2.value", out.fn());
  p->tap("src.value", [&](const kestrel::Packet& pk) {
    if (pk.header.seq == 5) {
      p->set_param("x2", "offset", 100);
      p->set_param("x2", "factor", 1);  // both before seq 5
    }
    if (pk.header.seq == 20) p->set_param("x2", "max", 110);
  });
  kestrel::RunResult r = p->run(no_series());
  ASSERT_TRUE(r.ok) << r.error;
  ASSERT_EQ(r.param_changes.size(), 3u);
  EXPECT_EQ(r.param_changes[0].param, "offset");
  EXPECT_EQ(r.param_changes[1].param, "factor");
  EXPECT_EQ(r.param_changes[2].param, "max");
  // The two changes made together apply together, before one call.
  const std::uint64_t first = r.param_changes[0].seq, second = r.param_changes[2].seq;
  EXPECT_EQ(r.param_changes[1].seq, first);
  EXPECT_LE(first, 5u);
  EXPECT_LE(second, 20u);
  EXPECT_GE(second, first);  // one apply takes all three where x2 fell behind
  if (GetParam() == "sequential") {
    EXPECT_EQ(first, 5u);
    EXPECT_EQ(second, 20u);
  }
  for (const auto& [seq, v] : out.by_seq) {
    std::int64_t want = seq < first ? 2 * std::int64_t(seq) : std::int64_t(seq) + 100;
    if (seq >= second) want = std::min<std::int64_t>(want, 110);
    EXPECT_EQ(v, want) << "seq " << seq;
  }
}

INSTANTIATE_TEST_SUITE_P(Executors, LiveParamsByExecutor,
                         testing::Values("sequential", "pipelined", "pool"));

TEST(LiveParams, RefusedChangesSayWhyAndChangeNothing) {
  auto p = load(chain("sequential", 20, R"(, "min": 0)"));
  Values out;
  p->tap("x2.value", out.fn());
  using Refusal = std::pair<int, std::string>;  // the reason (-1: accepted) and the message
  auto refused = [&](const std::string& node, const std::string& param, nlohmann::json v) {
    try {
      p->set_param(node, param, v);
    } catch (const kestrel::ParamRefused& e) {
      return Refusal(e.reason(), e.what());
    }
    return Refusal(-1, "accepted");
  };
  std::vector<Refusal> seen;
  p->tap("src.value", [&](const kestrel::Packet& pk) {
    if (pk.header.seq != 3) return;
    seen.push_back(refused("x2", "factor", 5000));
    seen.push_back(refused("x2", "factor", "three"));
    seen.push_back(refused("x2", "max", -1));  // below min: breaks the rule
    seen.push_back(refused("x2", "mode", "floor"));
    seen.push_back(refused("x2", "factr", 3));
    seen.push_back(refused("x3", "factor", 3));
    seen.push_back(refused("x2", "max_fps", 10));
  });
  kestrel::RunResult r = p->run(no_series());
  ASSERT_TRUE(r.ok) << r.error;
  ASSERT_EQ(seen.size(), 7u);
  using R = kestrel::ParamRefused;
  EXPECT_EQ(seen[0].first, R::kBadValue);
  EXPECT_THAT(seen[0].second, HasSubstr("node 'x2' (type 'test_scale'): param 'factor' expected "
                                        "a number in [-1000, 1000], got 5000"));
  EXPECT_EQ(seen[1].first, R::kBadValue);
  EXPECT_THAT(seen[1].second, HasSubstr("got \"three\""));
  EXPECT_EQ(seen[2].first, R::kBadValue);
  EXPECT_THAT(seen[2].second, HasSubstr("breaks rule 'min <= max': min is 0, max is -1"));
  EXPECT_EQ(seen[3].first, R::kNotLive);
  EXPECT_THAT(seen[3].second,
              HasSubstr("param 'mode' is not live (it is read once, at load); its live params: "
                        "factor, offset, min, max"));
  EXPECT_EQ(seen[4].first, R::kNotFound);
  EXPECT_THAT(seen[4].second, HasSubstr("has no param 'factr' (did you mean 'factor'?)"));
  EXPECT_EQ(seen[5].first, R::kNotFound);
  EXPECT_THAT(seen[5].second, HasSubstr("no node 'x3' in the graph (did you mean 'x2'?)"));
  EXPECT_EQ(seen[6].first, R::kNotLive);
  EXPECT_THAT(seen[6].second, HasSubstr("max_fps paces sources only"));
  for (const auto& [seq, v] : out.by_seq) EXPECT_EQ(v, 2 * std::int64_t(seq)) << "seq " << seq;
  EXPECT_TRUE(r.param_changes.empty());
  EXPECT_EQ(p->live_params()["x2"]["factor"], 2);
}

// A reentrant node's calls overlap under the pool: its change waits until none is inside,
// and no later call starts before it is applied (the node counts a configure that found a
// call inside; TSan sees a configure racing a call's read of the param).
TEST(LiveParams, PoolAppliesAReentrantNodesChangeBetweenCalls) {
  auto p = load(R"({"executor": {"kind": "pool", "threads": 4}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 120, "width": 4, "height": 4}},
    {"id": "r", "type": "test_reentrant", "inputs": {"image": "src.image"},
     "params": {"micros": 300}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "r.image"}}]})");
  p->tap("src.image", [&](const kestrel::Packet& pk) {
    if (pk.header.seq % 30 == 10) p->set_param("r", "micros", 200 + int(pk.header.seq));
  });
  kestrel::RunResult r = p->run(no_series());
  ASSERT_TRUE(r.ok) << r.error;
  const kestrel::NodeStats* n = r.find("r");
  ASSERT_NE(n, nullptr);
  EXPECT_EQ(n->calls, 120u);
  EXPECT_EQ(n->metrics.at("configure_overlaps"), 0);
  ASSERT_EQ(r.param_changes.size(), 4u);
  for (std::size_t i = 0; i < 4; ++i) {
    EXPECT_EQ(r.param_changes[i].to, 210 + 30 * int(i));
    // Made as src emitted seq 10 + 30i: applied before r's call of that seq at the latest
    // (earlier where src ran ahead of r).
    EXPECT_LE(r.param_changes[i].seq, 10u + 30 * i);
    if (i > 0) {
      EXPECT_GT(r.param_changes[i].seq, r.param_changes[i - 1].seq);
    }
  }
  EXPECT_EQ(p->live_params()["r"]["micros"], 300);  // the last change
}

TEST(LiveParams, SourceRateChangesWhileRunning) {
  auto p = load(R"({"executor": {"kind": "sequential"}, "nodes": [
    {"id": "src", "type": "test_counter", "max_fps": 5000, "params": {"count": 11, "width": 4, "height": 4}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "src.image"}}]})");
  std::vector<std::int64_t> capture;
  p->tap("src.image", [&](const kestrel::Packet& pk) {
    capture.push_back(pk.header.capture_ns);
    if (pk.header.seq == 2) p->set_param("src", "max_fps", 50);
  });
  kestrel::RunResult r = p->run();
  ASSERT_TRUE(r.ok) << r.error;
  ASSERT_EQ(r.param_changes.size(), 1u);
  EXPECT_EQ(r.param_changes[0].param, "max_fps");
  EXPECT_EQ(r.param_changes[0].from, 5000.0);
  EXPECT_EQ(r.param_changes[0].seq, 3u);  // the source's next tick
  EXPECT_EQ(r.series.back().nodes[0].params.at("max_fps"), 50.0);
  // Paced at 50 fps from then on: each due time is at least 20 ms after the one before and
  // a tick never comes before its due time (nor more than a period after it without the
  // schedule restarting), so seq 4 to 10 span at least five periods, however loaded the
  // machine (a load only makes them later).
  ASSERT_EQ(capture.size(), 11u);
  EXPECT_GE(capture[10] - capture[4], 5 * 20'000'000);
  EXPECT_THROW(p->set_param("src", "max_fps", 0), kestrel::ParamRefused);
}

// The HTTP endpoint answers as set_param does, with 200/400/404/409 and the reason.
TEST(LiveParams, ControlEndpoint) {
  auto p = load(R"({"executor": {"kind": "pipelined"}, "nodes": [
    {"id": "src", "type": "test_counter", "max_fps": 200, "params": {"count": 0, "width": 4, "height": 4}},
    {"id": "x2", "type": "test_scale", "inputs": {"value": "src.value"}, "params": {"factor": 2}}]})");
  std::atomic<bool> seen{false};  // x2 emitted a value scaled by the new factor
  p->tap("x2.value", [&](const kestrel::Packet& pk) {
    if (pk.header.seq > 0 && pk.as<kestrel_test::Value>()->v == 3 * std::int64_t(pk.header.seq))
      seen = true;
  });
  kestrel::ControlServer control(*p, "127.0.0.1:0");
  ASSERT_GT(control.port(), 0);
  kestrel::RunResult r;
  std::thread runner([&] { r = p->run(no_series()); });
  httplib::Client client("127.0.0.1", control.port());
  auto get = client.Get("/params");
  ASSERT_TRUE(get);
  EXPECT_EQ(get->status, 200);
  nlohmann::json all = nlohmann::json::parse(get->body);
  EXPECT_EQ(all["x2"]["factor"], 2);
  EXPECT_EQ(all["src"]["max_fps"], 200.0);
  auto post = client.Post("/params/x2/factor", "3", "application/json");
  ASSERT_TRUE(post);
  EXPECT_EQ(post->status, 200) << post->body;
  EXPECT_EQ(nlohmann::json::parse(post->body)["to"], 3);
  auto bad = client.Post("/params/x2/factor", "5000", "application/json");
  ASSERT_TRUE(bad);
  EXPECT_EQ(bad->status, 400);
  EXPECT_THAT(nlohmann::json::parse(bad->body)["error"].get<std::string>(),
              HasSubstr("expected a number in [-1000, 1000], got 5000"));
  auto fixed = client.Post("/params/x2/mode", "floor", "text/plain");
  ASSERT_TRUE(fixed);
  EXPECT_EQ(fixed->status, 409);
  httplib::Headers from_page = {{"Origin", "http://example.com"}};
  auto page = client.Post("/params/x2/factor", from_page, "4", "text/plain");
  ASSERT_TRUE(page);
  EXPECT_EQ(page->status, 403);
  auto not_utf8 = client.Post("/params/x2/factor", std::string("\xff\xfe"), "text/plain");
  ASSERT_TRUE(not_utf8);
  EXPECT_EQ(not_utf8->status, 400);
  auto slow = client.Post("/params/src/max_fps", "1e-11", "application/json");
  ASSERT_TRUE(slow);
  EXPECT_EQ(slow->status, 400);
  EXPECT_THAT(slow->body, HasSubstr("max_fps expected a number in [0.001, 1000000]"));
  auto missing = client.Post("/params/nope/factor", "1", "application/json");
  ASSERT_TRUE(missing);
  EXPECT_EQ(missing->status, 404);
  EXPECT_EQ(client.Get("/params/x2/factor")->body, "3\n");
  auto level = client.Post("/log/x2", "debug", "text/plain");
  ASSERT_TRUE(level);
  EXPECT_EQ(level->status, 200) << level->body;
  auto bad_level = client.Post("/log/x2", "loud", "text/plain");
  ASSERT_TRUE(bad_level);
  EXPECT_EQ(bad_level->status, 400);
  EXPECT_THAT(bad_level->body, HasSubstr("expected a log level (trace, debug, info, warn, error, "
                                         "off), got 'loud'"));
  auto no_node = client.Post("/log/x9", "debug", "text/plain");
  ASSERT_TRUE(no_node);
  EXPECT_EQ(no_node->status, 404);
  // From the next call on: wait until x2 has emitted with the new factor (5 s at most).
  for (int i = 0; i < 500 && !seen; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  p->request_stop();
  runner.join();
  EXPECT_TRUE(seen);
  ASSERT_TRUE(r.ok) << r.error;
  ASSERT_EQ(r.param_changes.size(), 1u);
  EXPECT_EQ(r.param_changes[0].to, 3);
}

}  // namespace
