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
  LocalQueue(std::size_t capacity, Policy policy)
      : cap_(capacity), latest_(policy == Policy::kLatest), ring_(4), mask_(3) {}
  // Returns how many packets the `latest` policy overwrote (0 or 1).
  int push(Packet&& p) {
    int dropped = 0;
    if (latest_ && size_ == cap_) {
      pop_front();
      dropped = 1;
    }
    if (size_ > mask_) grow();
    ring_[(head_ + size_) & mask_] = std::move(p);
    if (++size_ > max_size_) max_size_ = size_;
    return dropped;
  }
  // The slot is left empty by the move: nothing to reset.
  bool pop(Packet& out) {
    if (size_ == 0) return false;
    out = std::move(ring_[head_]);
    head_ = (head_ + 1) & mask_;
    --size_;
    return true;
  }
  std::size_t size() const { return size_; }
  std::size_t max_size() const { return max_size_; }

 private:
  void pop_front() {
    ring_[head_] = Packet{};
    head_ = (head_ + 1) & mask_;
    --size_;
  }
  void grow() {
    std::vector<Packet> bigger(ring_.size() * 2);
    for (std::size_t i = 0; i < size_; ++i) bigger[i] = std::move(ring_[(head_ + i) & mask_]);
    ring_ = std::move(bigger);
    mask_ = ring_.size() - 1;
    head_ = 0;
  }
  std::size_t cap_;
  bool latest_;
  std::vector<Packet> ring_;
  std::size_t mask_;
  std::size_t head_ = 0, size_ = 0, max_size_ = 0;
};

// An edge: its queue, whether its producer has finished, and the consuming input's counters.
struct EdgeState {
  LocalQueue q;
  LiveInput* in;
  bool closed = false;
  std::size_t published = 0;  // the depth the monitor last saw
};

// The queues of a run. Depths are published once a tick ends, not at every push and pop: a
// depth inside a tick is transient, and two counter stores per hop are ~5% of a hop's cost.
struct Queues {
  std::vector<EdgeState> e;
  bool pop(std::size_t i, Packet& p) { return e[i].q.pop(p); }
  bool finished(std::size_t i) const { return e[i].closed && e[i].q.size() == 0; }
  [[gnu::always_inline]] void push(std::size_t i, Packet&& p) {
    EdgeState& s = e[i];
    if (s.q.push(std::move(p))) ++s.in->dropped;
  }
  void publish_depths() {
    for (EdgeState& s : e) {
      if (s.q.size() == s.published) continue;
      s.published = s.q.size();
      s.in->depth = s.published;
    }
  }
};

}  // namespace

RunResult run_sequential(RtGraph& g, RunControl& control, const RunOptions& options) {
  Queues queues;
  for (const auto& e : g.edges) {
    queues.e.push_back({LocalQueue(e.capacity, e.policy), &g.nodes[e.to].stats.inputs[e.to_port]});
  }
  std::vector<std::vector<Packet>> staged(g.nodes.size()), latest(g.nodes.size());
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    staged[i].resize(g.nodes[i].input_edge.size());
    latest[i].resize(g.nodes[i].input_edge.size());
  }
  auto push = [&](std::size_t e, Packet&& p) { queues.push(e, std::move(p)); };
  // One thread runs every node: the monitor splits its CPU time by wall time per node.
  ThreadSlot& thread = g.threads.front();
  thread.enter();
  SteadyFromCycles steady;

  std::vector<std::size_t> sources, downstream;
  for (std::size_t i : g.order) (g.nodes[i].source ? sources : downstream).push_back(i);
  const std::int64_t t_start = now_ns();
  struct Source {
    std::size_t index;
    RtNode* n;
    SourceClock clock;
    bool active = true;
  };
  std::vector<Source> srcs;
  for (std::size_t s : sources) {
    RtNode& n = g.nodes[s];
    double fps = n.max_fps > 0 ? n.max_fps : g.executor.max_fps;
    srcs.push_back({s, &n, SourceClock(fps, options, t_start)});
  }
  std::size_t n_active = srcs.size();

  auto close_source = [&](Source& src) {
    src.active = false;
    --n_active;
    for (const auto& edges : src.n->out_edges) {
      for (std::size_t e : edges) queues.e[e].closed = true;
    }
  };

  // The downstream nodes in topological order, with what their hot path needs at hand. A
  // node whose error stopped the run drains its inputs without processing them, as in the
  // pipelined executor.
  struct Step {
    std::size_t index;
    RtNode* n;
    std::vector<Packet>* staged;
    std::vector<Packet>* latest;
    bool failed = false;
  };
  std::vector<Step> steps;
  for (std::size_t i : downstream) steps.push_back({i, &g.nodes[i], &staged[i], &latest[i]});

  // Runs every downstream node while it has complete input sets; returns the cycle count at
  // the end of the last call. One clock read per call: a node's end is the next one's start.
  auto run_downstream = [&](std::uint64_t t_prev) {
    for (Step& step : steps) {
      RtNode& n = *step.n;
      for (;;) {
        SetState st = form_set(n, *step.staged, *step.latest, queues);
        if (st != SetState::kReady) {
          if (st == SetState::kExhausted) {
            for (const auto& edges : n.out_edges) {
              for (std::size_t e : edges) queues.e[e].closed = true;
            }
          }
          break;
        }
        if (step.failed) {
          ContextAccess::clear_inputs(*n.ctx);
          continue;
        }
        ++n.stats.calls;
        bool ok = call_process(n, control);
        std::uint64_t t = CycleClock::now();
        account_call(g, n, step.index, thread, steady, t_prev, t);
        t_prev = t;
        ContextAccess::clear_inputs(*n.ctx);
        if (ok)
          deliver(n, control, push);
        else
          step.failed = n.on_error == OnError::kStop;
      }
    }
    return t_prev;
  };

  // The end of the previous tick's last call starts the next tick: its time is the tick's
  // (capture time, limits, pacing) unless the tick has to sleep first.
  std::uint64_t t0 = CycleClock::now();
  while (n_active > 0) {
    // The source due soonest ticks next (ties: topological order).
    Source* next = nullptr;
    for (Source& c : srcs) {
      if (c.active && (!next || c.clock.next_due_ns < next->clock.next_due_ns)) next = &c;
    }
    Source& source = *next;
    RtNode& src = *source.n;
    SourceClock& clock = source.clock;
    std::int64_t now = steady.at(t0);
    if (control.stopping() || clock.limits_reached(now)) {
      close_source(source);
      t0 = run_downstream(t0);
      continue;
    }
    if (clock.period_ns > 0) {
      std::int64_t due = clock.take_due(now);
      if (due > now) {
        bool woke = control.sleep_until(due);
        t0 = CycleClock::now();
        if (!woke) continue;
        now = steady.at(t0);
      }
    }
    ContextAccess::begin(*src.ctx, PacketHeader{clock.ticks, now});
    refresh_latest(src, latest[source.index], queues);
    ++clock.ticks;
    ++src.stats.calls;
    bool ok = call_process(src, control);
    std::uint64_t t1 = CycleClock::now();
    account_call(g, src, source.index, thread, steady, t0, t1);
    ContextAccess::clear_inputs(*src.ctx);
    if (ok) deliver(src, control, push);
    if (src.ctx->end_of_stream_requested()) close_source(source);
    t0 = run_downstream(t1);
    queues.publish_depths();
  }
  // Whatever is still queued (sets that never matched) is dropped and counted; the deepest
  // each queue was is published now, as the pipelined executor does.
  for (EdgeState& s : queues.e) {
    s.in->dropped += s.q.size();
    if (s.q.max_size() > s.in->max_depth) s.in->max_depth = s.q.max_size();
    s.in->depth = 0;
  }
  thread.leave();
  RunResult r;
  r.wall_ns = now_ns() - t_start;
  return r;
}

}  // namespace kestrel::detail
