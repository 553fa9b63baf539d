// The sequential executor: one thread, topological order, every source tick runs to the end
// of the graph before the next. Deterministic; the reference for tests and single-core boards.
#include <algorithm>

#include "cycle_clock.hpp"
#include "kestrel/clock.hpp"
#include "runtime.hpp"

namespace kestrel::detail {

namespace {

// A growable ring of packets; one per edge.
class LocalQueue {
 public:
  LocalQueue(std::size_t capacity, Policy policy) : cap_(capacity), policy_(policy), ring_(4) {}
  // Returns how many packets the `latest` policy overwrote (0 or 1).
  int push(Packet&& p) {
    int dropped = 0;
    if (policy_ == Policy::kLatest && size_ == cap_) {
      pop_front();
      dropped = 1;
    }
    if (size_ == ring_.size()) grow();
    ring_[(head_ + size_) & (ring_.size() - 1)] = std::move(p);
    ++size_;
    return dropped;
  }
  bool pop(Packet& out) {
    if (size_ == 0) return false;
    out = std::move(ring_[head_]);
    pop_front();
    return true;
  }
  std::size_t size() const { return size_; }

 private:
  void pop_front() {
    ring_[head_] = Packet{};
    head_ = (head_ + 1) & (ring_.size() - 1);
    --size_;
  }
  void grow() {
    std::vector<Packet> bigger(ring_.size() * 2);
    for (std::size_t i = 0; i < size_; ++i)
      bigger[i] = std::move(ring_[(head_ + i) & (ring_.size() - 1)]);
    ring_ = std::move(bigger);
    head_ = 0;
  }
  std::size_t cap_;
  Policy policy_;
  std::vector<Packet> ring_;
  std::size_t head_ = 0, size_ = 0;
};

struct Queues {
  std::vector<LocalQueue> q;
  std::vector<bool> closed;
  std::vector<LiveInput*> stats;  // per edge: the consuming input's counters
  bool pop(std::size_t e, Packet& p) {
    if (!q[e].pop(p)) return false;
    stats[e]->depth = q[e].size();
    return true;
  }
  bool finished(std::size_t e) const { return closed[e] && q[e].size() == 0; }
};

}  // namespace

RunResult run_sequential(RtGraph& g, RunControl& control, const RunOptions& options) {
  Queues queues;
  for (const auto& e : g.edges) queues.q.emplace_back(e.capacity, e.policy);
  queues.closed.assign(g.edges.size(), false);
  std::vector<std::vector<Packet>> staged(g.nodes.size()), latest(g.nodes.size());
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    staged[i].resize(g.nodes[i].input_edge.size());
    latest[i].resize(g.nodes[i].input_edge.size());
  }
  for (const auto& e : g.edges) queues.stats.push_back(&g.nodes[e.to].stats.inputs[e.to_port]);
  auto push = [&](std::size_t e, Packet&& p) {
    LiveInput& in = *queues.stats[e];
    LocalQueue& q = queues.q[e];
    if (q.push(std::move(p))) ++in.dropped;
    in.depth = q.size();
    if (q.size() > in.max_depth) in.max_depth = q.size();
  };
  // One thread runs every node: the monitor splits its CPU time by wall time per node.
  ThreadSlot& thread = g.threads.front();
  thread.enter();
  SteadyFromCycles steady;

  std::vector<std::size_t> sources, downstream;
  for (std::size_t i : g.order) (g.nodes[i].source ? sources : downstream).push_back(i);
  const std::int64_t t_start = now_ns();
  std::vector<SourceClock> clocks;
  for (std::size_t s : sources) {
    double fps = g.nodes[s].max_fps > 0 ? g.nodes[s].max_fps : g.executor.max_fps;
    clocks.emplace_back(fps, options, t_start);
  }
  std::vector<bool> active(sources.size(), true);
  std::size_t n_active = sources.size();

  auto close_source = [&](std::size_t k) {
    active[k] = false;
    --n_active;
    for (const auto& edges : g.nodes[sources[k]].out_edges) {
      for (std::size_t e : edges) queues.closed[e] = true;
    }
  };

  // A node whose error stopped the run drains its inputs without processing them, as in the
  // pipelined executor.
  std::vector<bool> failed(g.nodes.size(), false);

  // Runs every downstream node while it has complete input sets. One clock read per call:
  // a node's end is the next one's start.
  auto run_downstream = [&](std::uint64_t t_prev) {
    for (std::size_t i : downstream) {
      RtNode& n = g.nodes[i];
      for (;;) {
        SetState st = form_set(n, staged[i], latest[i], queues);
        if (st != SetState::kReady) {
          if (st == SetState::kExhausted) {
            for (const auto& edges : n.out_edges) {
              for (std::size_t e : edges) queues.closed[e] = true;
            }
          }
          break;
        }
        if (failed[i]) {
          ContextAccess::clear_inputs(*n.ctx);
          continue;
        }
        ++n.stats.calls;
        bool ok = call_process(n, control);
        std::uint64_t t = CycleClock::now();
        account_call(g, i, thread, steady, t_prev, t);
        t_prev = t;
        ContextAccess::clear_inputs(*n.ctx);
        if (ok)
          deliver(n, control, push);
        else
          failed[i] = n.on_error == OnError::kStop;
      }
    }
  };

  while (n_active > 0) {
    // The source due soonest ticks next (ties: topological order).
    std::size_t k = sources.size();
    for (std::size_t j = 0; j < sources.size(); ++j) {
      if (active[j] && (k == sources.size() || clocks[j].next_due_ns < clocks[k].next_due_ns))
        k = j;
    }
    RtNode& src = g.nodes[sources[k]];
    SourceClock& clock = clocks[k];
    // One cycle-counter read gives the tick's time (capture time, limits, pacing) and the
    // start of the source's call: a steady_clock read costs twice as much.
    std::uint64_t t0 = CycleClock::now();
    std::int64_t now = steady.at(t0);
    if (control.stopping() || clock.limits_reached(now)) {
      close_source(k);
      run_downstream(t0);
      continue;
    }
    if (clock.period_ns > 0) {
      std::int64_t due = clock.take_due(now);
      if (due > now) {
        if (!control.sleep_until(due)) continue;
        t0 = CycleClock::now();
        now = steady.at(t0);
      }
    }
    ContextAccess::begin(*src.ctx, PacketHeader{clock.ticks, now});
    refresh_latest(src, latest[sources[k]], queues);
    ++clock.ticks;
    ++src.stats.calls;
    bool ok = call_process(src, control);
    std::uint64_t t1 = CycleClock::now();
    account_call(g, sources[k], thread, steady, t0, t1);
    ContextAccess::clear_inputs(*src.ctx);
    if (ok) deliver(src, control, push);
    if (src.ctx->end_of_stream_requested()) close_source(k);
    run_downstream(t1);
  }
  // Whatever is still queued (sets that never matched) is dropped and counted.
  for (std::size_t e = 0; e < g.edges.size(); ++e) {
    g.nodes[g.edges[e].to].stats.inputs[g.edges[e].to_port].dropped += queues.q[e].size();
  }
  thread.leave();
  RunResult r;
  r.wall_ns = now_ns() - t_start;
  return r;
}

}  // namespace kestrel::detail
