// The pipelined executor: a worker thread per node and a bounded single-producer,
// single-consumer queue per edge, so stages overlap across cores.
//
// Handoff: waking a sleeping thread costs microseconds (a futex round trip ~1 us on the
// 2-core development VM, the wake-up latency of an idle core 4-30 us; tests/bench/micro_bench
// and passthrough.sh), a spinning round trip ~460 ns. So an idle worker spins briefly and then
// yields for `spin_us` before it sleeps on its doorbell (a futex), or, fed by paced sources,
// sleeps at once and wakes just before its next packet is due (see anticipation below); a
// producer rings a consumer's doorbell only when that consumer sleeps, a consumer wakes a
// blocked producer only once its queue is half empty, and a woken worker drains everything
// queued before it waits again.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <system_error>
#include <thread>

#if defined(__linux__)
#include <sched.h>
#include <sys/prctl.h>
#endif

#include "cycle_clock.hpp"
#include "doorbell.hpp"
#include "executor.hpp"
#include "kestrel/clock.hpp"
#include "runtime.hpp"

namespace kestrel::detail {

namespace {

// Bounded SPSC ring. `block`: the producer waits for space. `latest`: a full queue drops its
// oldest packet; since that moves the consumer's index, both sides take a small lock then.
// Each side keeps the last index it read of the other's and reads the shared one again only
// when its copy says full (producer) or empty (consumer): the index cache lines then move
// between cores once per batch, not on every packet.
class EdgeQueue {
 public:
  EdgeQueue(std::size_t capacity, Policy policy, Counter& depth)
      : cap_(capacity), policy_(policy), depth_(depth) {
    std::size_t n = 1;
    while (n < capacity) n <<= 1;
    slots_.resize(n);
    mask_ = n - 1;
  }

  // Producer side. False when full under `block`.
  bool try_push(Packet& p) {
    if (consumer_gone_.load(std::memory_order_acquire)) {
      p = Packet{};
      ++discarded_;
      return true;
    }
    if (policy_ == Policy::kLatest) {
      std::lock_guard lock(mu_);
      std::uint64_t t = tail_.load(std::memory_order_relaxed);
      std::uint64_t h = head_.load(std::memory_order_relaxed);
      if (t - h >= cap_) {
        slots_[h & mask_].p = Packet{};
        head_.store(++h, std::memory_order_seq_cst);
        overwritten_.fetch_add(1, std::memory_order_relaxed);
      }
      slots_[t & mask_].p = std::move(p);
      tail_.store(t + 1, std::memory_order_seq_cst);
      note_depth(t + 1 - h);
      return true;
    }
    std::uint64_t t = tail_.load(std::memory_order_relaxed);
    if (t - head_seen_ >= cap_) {
      head_seen_ = head_.load(std::memory_order_acquire);
      if (t - head_seen_ >= cap_) {
        depth_ = cap_;  // the consumer publishes depth as it pops; a stalled one cannot
        return false;
      }
    }
    slots_[t & mask_].p = std::move(p);
    tail_.store(t + 1, std::memory_order_seq_cst);
    return true;
  }
  // Consumer side. `left` is what the consumer knows is still queued after this packet (at
  // least that many are).
  bool try_pop(Packet& out, std::uint64_t& left) {
    if (policy_ == Policy::kLatest) {
      std::lock_guard lock(mu_);
      return pop_unlocked(out, left);
    }
    return pop_unlocked(out, left);
  }
  bool empty() const {
    return head_.load(std::memory_order_seq_cst) == tail_.load(std::memory_order_seq_cst);
  }
  std::size_t capacity() const { return cap_; }
  bool full() const {
    return tail_.load(std::memory_order_seq_cst) - head_.load(std::memory_order_seq_cst) >= cap_;
  }
  void close() { closed_.store(true, std::memory_order_seq_cst); }
  bool closed() const { return closed_.load(std::memory_order_seq_cst); }
  void consumer_gone() { consumer_gone_.store(true, std::memory_order_seq_cst); }
  bool is_consumer_gone() const { return consumer_gone_.load(std::memory_order_seq_cst); }
  // Producer side: a packet that will never be queued (an abort came while it waited).
  void discard(Packet& p) {
    p = Packet{};
    ++discarded_;
  }
  // After the run: packets lost to `latest`, to a finished consumer, or left queued.
  std::uint64_t overwritten() const { return overwritten_.load(std::memory_order_relaxed); }
  std::uint64_t discarded() const { return discarded_; }
  std::uint64_t left() const { return tail_.load() - head_.load(); }
  std::uint64_t max_depth() const { return max_depth_; }
  // Consumer side: what its last pop knew was still queued behind the packet it took.
  std::uint64_t known_left() const { return known_left_; }

  Doorbell* producer = nullptr;
  Doorbell* consumer = nullptr;

 private:
  bool pop_unlocked(Packet& out, std::uint64_t& left) {
    std::uint64_t h = head_.load(std::memory_order_relaxed);
    if (h >= tail_seen_) {
      // The depth is exact here, and this is where it peaks: the consumer comes back to
      // what piled up while it was busy.
      tail_seen_ = tail_.load(std::memory_order_acquire);
      note_depth(tail_seen_ - h);
      if (h == tail_seen_) return false;
    }
    out = std::move(slots_[h & mask_].p);
    head_.store(h + 1, std::memory_order_seq_cst);
    left = known_left_ = tail_seen_ - (h + 1);
    return true;
  }
  // The consumer's (under `latest`, either side's under the lock).
  void note_depth(std::uint64_t d) {
    depth_ = d;
    if (d > max_depth_) max_depth_ = d;
  }

  // One cache line per slot: a packet handed between cores moves one line, not two.
  struct alignas(64) Slot {
    Packet p;
  };
  std::vector<Slot> slots_;
  std::size_t mask_ = 0, cap_;
  Policy policy_;
  Counter& depth_;  // the consuming input's gauge
  alignas(64) std::atomic<std::uint64_t> head_{0};
  alignas(64) std::atomic<std::uint64_t> tail_{0};
  alignas(64) std::uint64_t head_seen_ = 0, discarded_ = 0;  // producer-only
  alignas(64) std::uint64_t tail_seen_ = 0, max_depth_ = 0, known_left_ = 0;  // consumer-only
  alignas(64) std::atomic<bool> closed_{false}, consumer_gone_{false};
  std::atomic<std::uint64_t> overwritten_{0};
  std::mutex mu_;
};

struct Worker {
  Doorbell bell;
  std::vector<Packet> staged, latest;
};

struct PipelinedQueues {
  std::vector<std::unique_ptr<EdgeQueue>>& q;
  bool pop(std::size_t e, Packet& p) {
    EdgeQueue& queue = *q[e];
    std::uint64_t left = 0;
    if (!queue.try_pop(p, left)) return false;
    // A producer waiting for space is woken once the queue is half empty, not at the first
    // free slot: it then refills a batch instead of ping-ponging one packet per wake-up.
    if (left <= queue.capacity() / 2) queue.producer->ring();
    return true;
  }
  bool finished(std::size_t e) const { return q[e]->closed() && q[e]->empty(); }
  std::size_t queued(std::size_t e) const { return q[e]->known_left(); }
};

RunResult run_pipelined(RtGraph& g, RunControl& control, const RunOptions& options) {
  std::vector<std::unique_ptr<EdgeQueue>> edges;
  std::vector<std::unique_ptr<Worker>> workers;
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    auto w = std::make_unique<Worker>();
    w->staged.resize(g.nodes[i].input_edge.size());
    w->latest.resize(g.nodes[i].input_edge.size());
    workers.push_back(std::move(w));
  }
  for (const auto& e : g.edges) {
    auto q = std::make_unique<EdgeQueue>(e.capacity, e.policy,
                                         g.nodes[e.to].stats.inputs[e.to_port].depth);
    q->producer = &workers[e.from]->bell;
    q->consumer = &workers[e.to]->bell;
    edges.push_back(std::move(q));
  }
  const std::int64_t spin_ns = static_cast<std::int64_t>(g.executor.spin_us * 1000);
  const std::int64_t t_start = now_ns();
  std::vector<LiveInput*> edge_stats;
  for (const auto& e : g.edges) edge_stats.push_back(&g.nodes[e.to].stats.inputs[e.to_port]);

  // A push that finds its queue full waits for room, unless an abort comes first: then the
  // packet is discarded (counted as dropped at the consumer's input).
  auto push = [&](Worker& self, RtNode& n, std::size_t e, Packet&& p) {
    EdgeQueue& q = *edges[e];
    if (!q.try_push(p)) {
      std::uint64_t c0 = CycleClock::now();
      while (!q.try_push(p)) {
        if (control.aborting()) {
          q.discard(p);
          break;
        }
        self.bell.wait(
            [&] { return !q.full() || q.is_consumer_gone() || control.aborting_seq_cst(); },
            spin_ns);
      }
      n.stats.blocked_ns += CycleClock::to_ns(CycleClock::now() - c0);
    }
    q.consumer->ring();
  };

  auto close_outputs = [&](RtNode& n) {
    for (const auto& out : n.out_edges) {
      for (std::size_t e : out) {
        edges[e]->close();
        edges[e]->consumer->ring();
      }
    }
  };
  // A finished consumer frees producers that would wait on it forever.
  auto release_inputs = [&](RtNode& n) {
    for (int e : n.input_edge) {
      if (e < 0) continue;
      edges[static_cast<std::size_t>(e)]->consumer_gone();
      edges[static_cast<std::size_t>(e)]->producer->ring();
    }
  };

  // Anticipation. A worker whose sets all come from paced sources of one period knows when
  // its next packet is due: one period after its last. Rather than spin after each packet
  // and then sleep until a producer's futex wakes it (which costs 4-30 us on an idle core),
  // it sleeps at once and wakes `anticipate_us` before the packet is due, then spins for it
  // (up to twice that). Only where such workers are no more than the cores: more, and their
  // spinning would take the cores from the threads they wait for.
  std::vector<std::int64_t> period(g.nodes.size(), 0);
  std::size_t paced_workers = 0;
  for (std::size_t i : g.order) {
    RtNode& n = g.nodes[i];
    if (n.source) {
      double fps = source_fps(g, n);
      period[i] = fps > 0 ? static_cast<std::int64_t>(1e9 / fps) : 0;
      continue;
    }
    std::int64_t p = -1;
    for (std::size_t port : n.match_inputs) {
      const RtEdge& e = g.edges[static_cast<std::size_t>(n.input_edge[port])];
      if (!e.back_edge) p = (p < 0 || p == period[e.from]) ? period[e.from] : 0;
    }
    period[i] = std::max<std::int64_t>(p, 0);
    if (period[i] > 0) ++paced_workers;
  }
  const std::int64_t lead_ns = static_cast<std::int64_t>(g.executor.anticipate_us * 1000);
#if defined(__linux__)
  const bool anticipation = lead_ns > 0 && paced_workers > 0 && paced_workers <= usable_cores();
#else
  const bool anticipation = false;  // futex_wait has no deadline there
#endif
  // A paced thread's timed sleeps end within a microsecond of their deadline, not up to the
  // default 50 us late.
  auto punctual = [&](std::size_t idx) {
#if defined(__linux__)
    if (anticipation && period[idx] > 0) prctl(PR_SET_TIMERSLACK, 1000UL, 0UL, 0UL, 0UL);
#else
    (void)idx;
#endif
  };

  auto run_source = [&](std::size_t idx) {
    RtNode& n = g.nodes[idx];
    Worker& w = *workers[idx];
    g.threads[idx].enter();
    PipelinedQueues qs{edges};
    SourceClock clock(source_fps(g, n), options, t_start);
    SteadyFromCycles steady;
    punctual(idx);
    auto emit = [&](std::size_t e, Packet&& p) { push(w, n, e, std::move(p)); };
    for (;;) {
      std::int64_t now = now_ns();
      if (control.stopping() || clock.limits_reached(now)) break;
      clock.follow(source_fps(g, n), now);  // a live max_fps
      if (clock.period_ns > 0) {
        std::int64_t due = clock.take_due(now);
        if (due > now) {
          if (!control.sleep_until(due)) break;
          std::int64_t woke = now_ns();
          n.stats.wait_ns += static_cast<std::uint64_t>(woke - now);
          now = woke;
        }
      }
      begin_tick(n, clock, now, w.latest, qs);
      bool failed = false;  // a source's error stops the run (or, with skip, the tick is lost)
      run_call(g, n, idx, g.threads[idx], steady, control, CycleClock::now(), emit, failed);
      if (n.ctx->end_of_stream_requested()) break;
    }
    release_inputs(n);
    close_outputs(n);
    g.threads[idx].leave();
  };

  auto run_node = [&](std::size_t idx) {
    RtNode& n = g.nodes[idx];
    Worker& w = *workers[idx];
    g.threads[idx].enter();
    PipelinedQueues qs{edges};
    SteadyFromCycles steady;
    auto emit = [&](std::size_t e, Packet&& p) { push(w, n, e, std::move(p)); };
    auto ready = [&] {
      if (control.aborting_seq_cst()) return true;
      for (std::size_t i : n.match_inputs) {
        if (w.staged[i]) continue;
        EdgeQueue& q = *edges[static_cast<std::size_t>(n.input_edge[i])];
        if (!q.empty() || q.closed()) return true;
      }
      return false;
    };
    bool failed = false;
    const bool anticipate = anticipation && period[idx] > 0;
    punctual(idx);
    std::int64_t last_arrival = 0;  // when a wait last ended with something to do
    for (;;) {
      // An abort: stop taking sets; what is queued stays there and is counted as dropped.
      if (control.aborting()) [[unlikely]]
        break;
      SetState st = form_set(n, *n.ctx, w.staged, w.latest, qs);
      if (st == SetState::kExhausted) break;
      if (st == SetState::kWaiting) {
        std::uint64_t c0 = CycleClock::now();
        std::int64_t wake_at =
            anticipate && last_arrival > 0 ? last_arrival + period[idx] - lead_ns : 0;
        if (wake_at > steady.at(c0))
          w.bell.wait(ready, 0, wake_at, 2 * lead_ns);
        else
          w.bell.wait(ready, spin_ns);
        std::uint64_t c1 = CycleClock::now();
        n.stats.wait_ns += CycleClock::to_ns(c1 - c0);
        if (anticipate) last_arrival = steady.at(c1);
        continue;
      }
      if (failed) {  // after a stopping error: drain without processing
        ContextAccess::clear_inputs(*n.ctx);
        continue;
      }
      run_call(g, n, idx, g.threads[idx], steady, control, CycleClock::now(), emit, failed);
    }
    release_inputs(n);
    close_outputs(n);
    g.threads[idx].leave();
  };

  // An abort wakes every worker that sleeps, waiting for input or for room.
  control.set_abort_hook([&] {
    for (auto& w : workers) w->bell.ring();
  });
  std::vector<std::thread> threads;
  threads.reserve(g.nodes.size());
  std::size_t started = 0;
  try {
    for (std::size_t i : g.order) {
      if (g.nodes[i].source)
        threads.emplace_back(run_source, i);
      else
        threads.emplace_back(run_node, i);
      ++started;
    }
    spdlog::info("running {} nodes with the pipelined executor", g.nodes.size());
  } catch (const std::exception& e) {  // system_error, or bad_alloc for the thread's state
    // No thread (a process or memory limit): a run error, not std::terminate. The nodes
    // without one are treated as finished at once, so that the started threads neither wait
    // for their packets nor block on their queues: they stop and drain, and are joined.
    const RtNode& n = g.nodes[g.order[started]];
    control.fail("cannot start worker thread for node '" + n.id + "' (type '" + n.type +
                 "'): " + e.what());
    for (std::size_t k = started; k < g.order.size(); ++k) {
      release_inputs(g.nodes[g.order[k]]);
      close_outputs(g.nodes[g.order[k]]);
    }
  }
  for (auto& t : threads) t.join();
  control.set_abort_hook({});

  for (std::size_t e = 0; e < g.edges.size(); ++e) {
    LiveInput& in = *edge_stats[e];
    in.dropped += edges[e]->overwritten() + edges[e]->discarded() + edges[e]->left();
    if (edges[e]->max_depth() > in.max_depth) in.max_depth = edges[e]->max_depth();
    in.depth = 0;
  }
  // Part of a set staged when an abort came: received, never processed.
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    for (std::size_t k = 0; k < workers[i]->staged.size(); ++k) {
      if (!workers[i]->staged[k]) continue;
      workers[i]->staged[k] = Packet{};
      ++g.nodes[i].stats.inputs[k].dropped;
    }
  }
  RunResult r;
  r.wall_ns = now_ns() - t_start;
  return r;
}

class Pipelined final : public Executor {
 public:
  // A thread per node: each thread's CPU time is its node's.
  void plan_threads(RtGraph& g) override {
    for (std::size_t i = 0; i < g.nodes.size(); ++i) {
      auto& t = g.threads.emplace_back();
      t.size_for(g.nodes.size());
      t.nodes.push_back(i);
    }
  }
  RunResult run(RtGraph& g, RunControl& control, const RunOptions& options) override {
    return run_pipelined(g, control, options);
  }
};

}  // namespace

std::unique_ptr<Executor> make_pipelined() { return std::make_unique<Pipelined>(); }

}  // namespace kestrel::detail
