// The sequential executor: one thread, topological order, every source tick runs to the end
// of the graph before the next (as far as full queues let it: see SequentialQueues). Unpaced sources
// take turns. Deterministic; the reference for tests and single-core boards.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>

#include "cycle_clock.hpp"
#include "executor.hpp"
#include "kestrel/clock.hpp"
#include "local_queue.hpp"
#include "runtime.hpp"

namespace kestrel::detail {

namespace {

// An edge: its queue, whether its producer has finished, and the consuming input's counters.
struct EdgeState {
  LocalQueue q;
  LiveInput* in;
  bool closed = false;
  bool listed = false;        // in SequentialQueues::full
  std::size_t published = 0;  // the depth the monitor last saw
};

// The queues of a run. Depths are published once a tick ends, not at every push and pop: a
// depth inside a tick is transient, and two counter stores per hop are ~5% of a hop's cost.
//
// Back-pressure in one thread. Every tick runs the downstream nodes in topological order
// until none can form a set, so a queue still holds packets after a tick only where its
// consumer waits for another input (a join whose partner has not come) or is itself held
// back. A `block` queue is full when it holds its capacity; then its producer does not run
// (its input stays queued, and fills in turn) and a source that feeds a full queue does not
// tick, until the consumer takes from it. Nothing is lost, and a queue holds at most its
// capacity plus what one call emitted beyond the room left. Full queues are listed as
// pushes find them, and `attention` says whether the list (or an abort) needs a look, so
// that the hot path pays one relaxed load per call.
struct SequentialQueues {
  static constexpr unsigned kFull = 1, kAbort = 2;
  std::vector<EdgeState> e;
  std::vector<std::size_t> full;  // edges a push found full; pruned by any_full()
  // kFull while `full` is not empty; kAbort, set by the run's abort hook (another thread).
  std::atomic<unsigned> attention{0};
  bool pop(std::size_t i, Packet& p) { return e[i].q.pop(p); }
  std::size_t queued(std::size_t i) const { return e[i].q.size(); }
  bool finished(std::size_t i) const { return e[i].closed && e[i].q.size() == 0; }
  [[gnu::always_inline]] void push(std::size_t i, Packet&& p) {
    Pushed r = e[i].q.push(std::move(p));
    if (r != Pushed::kQueued) [[unlikely]]
      at_capacity(i, r);
  }
  void at_capacity(std::size_t i, Pushed r) {
    EdgeState& s = e[i];
    if (r == Pushed::kDropped) {
      ++s.in->dropped;
    } else if (!s.listed) {
      s.listed = true;
      full.push_back(i);
      attention.fetch_or(kFull, std::memory_order_relaxed);
    }
  }
  // Whether any `block` queue is full now; forgets those that have drained.
  bool any_full() {
    if (full.empty()) return false;
    std::erase_if(full, [&](std::size_t i) {
      if (e[i].q.full()) return false;
      e[i].listed = false;
      return true;
    });
    if (full.empty()) attention.fetch_and(~kFull, std::memory_order_relaxed);
    return !full.empty();
  }
  // Whether `n` must not run (or tick): one of its outputs feeds a full queue.
  bool holds_back(const RtNode& n) const {
    for (const auto& edges : n.out_edges) {
      for (std::size_t i : edges) {
        if (e[i].q.full()) return true;
      }
    }
    return false;
  }
  void publish_depths() {
    for (EdgeState& s : e) {
      if (s.q.size() == s.published) continue;
      s.published = s.q.size();
      s.in->depth = s.published;
    }
  }
};

RunResult run_sequential(RtGraph& g, RunControl& control, const RunOptions& options) {
  SequentialQueues queues;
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
    std::uint64_t turn = 0;  // when it last ticked, counted in ticks of the run
  };
  std::vector<Source> srcs;
  for (std::size_t s : sources) {
    RtNode& n = g.nodes[s];
    srcs.push_back({s, &n, SourceClock(source_fps(g, n), options, t_start)});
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
    // kHeld: its last call left one of its outputs full (only its own pushes fill them),
    // so it is looked at again before it may take a set; kDone: it can form no more sets.
    enum { kActive, kHeld, kDone } state = kActive;
  };
  std::vector<Step> steps;
  for (std::size_t i : downstream) steps.push_back({i, &g.nodes[i], &staged[i], &latest[i]});

  // A node that can form no more sets closes its outputs, and its inputs discard (counted)
  // from now on, as a pipelined worker's do once it has finished: nothing is ever held back
  // by a queue that nobody will read.
  auto finish = [&](Step& step) {
    step.state = Step::kDone;
    RtNode& n = *step.n;
    for (const auto& edges : n.out_edges) {
      for (std::size_t e : edges) queues.e[e].closed = true;
    }
    for (int e : n.input_edge) {
      if (e < 0) continue;
      EdgeState& s = queues.e[static_cast<std::size_t>(e)];
      s.in->dropped += s.q.consumer_gone();
    }
  };

  // Runs every downstream node while it has complete input sets and room downstream; returns
  // the cycle count at the end of the last call. One clock read per call: a node's end is the
  // next one's start. Per call, besides, one relaxed load: whether a queue filled or an abort
  // came. An abort leaves what is queued where it is.
  auto run_downstream = [&](std::uint64_t t_prev) {
    for (;;) {
      if (control.aborting()) return t_prev;
      bool held = false, moved = false;
      for (Step& step : steps) {
        RtNode& n = *step.n;
        if (step.state != Step::kActive) [[unlikely]] {
          if (step.state == Step::kDone) continue;
          if (queues.any_full() && queues.holds_back(n)) {
            held = true;
            continue;
          }
          step.state = Step::kActive;
        }
        for (;;) {
          SetState st = form_set(n, *n.ctx, *step.staged, *step.latest, queues);
          if (st != SetState::kReady) {
            if (st == SetState::kExhausted) {
              finish(step);
              moved = true;
            }
            break;
          }
          moved = true;
          if (step.failed) {
            ContextAccess::clear_inputs(*n.ctx);
            continue;
          }
          t_prev = run_call(g, n, step.index, thread, steady, control, t_prev, push, step.failed);
          if (queues.attention.load(std::memory_order_relaxed)) [[unlikely]] {
            if (control.aborting()) return t_prev;
            if (queues.any_full() && queues.holds_back(n)) {
              step.state = Step::kHeld;
              held = true;
              break;
            }
          }
        }
      }
      // A node held back in this pass may have room now that a later one took a set.
      if (!held || !moved) return t_prev;
    }
  };

  // Every source is held back and no node can take from the full queues: their consumers
  // wait for packets on other inputs that cannot come. The pipelined executor would wait
  // forever; here the run ends with an error naming the queues.
  auto stalled = [&] {
    std::vector<std::pair<std::size_t, std::size_t>> full;
    for (std::size_t i : queues.full) full.emplace_back(i, queues.e[i].q.size());
    return stall_message(g, "sequential", full);
  };

  // An abort is seen at the next call's end (see run_downstream); the hook is set before the
  // flag is read, so that an abort that came first is not missed.
  control.set_abort_hook([&] { queues.attention.fetch_or(SequentialQueues::kAbort); });
  if (control.aborting()) queues.attention.fetch_or(SequentialQueues::kAbort);
  spdlog::info("running {} nodes with the sequential executor", g.nodes.size());
  // The end of the previous tick's last call starts the next tick: its time is the tick's
  // (capture time, limits, pacing) unless the tick has to sleep first.
  std::uint64_t t0 = CycleClock::now();
  std::uint64_t turns = 0;
  std::int64_t unpaced_due = t_start;
  while (n_active > 0) {
    std::int64_t now = steady.at(t0);
    if (control.stopping()) {
      for (Source& c : srcs) {
        if (c.active) close_source(c);
      }
      t0 = run_downstream(t0);
      break;
    }
    // Sources at their limits close. Of the others, those that feed no full queue may tick:
    // the one due soonest, and of those equally due the one that ticked least recently. An
    // unpaced source is due again as soon as it has ticked, so unpaced sources take turns
    // (and a paced one ticks once its time has come), rather than the first running to its
    // end while the second's partners pile up in a join.
    const bool holding = queues.any_full();
    bool closed = false;
    Source* next = nullptr;
    for (Source& c : srcs) {
      if (!c.active) continue;
      if (c.clock.limits_reached(now)) {
        close_source(c);
        closed = true;
        continue;
      }
      if (holding && queues.holds_back(*c.n)) continue;
      if (!next || c.clock.next_due_ns < next->clock.next_due_ns ||
          (c.clock.next_due_ns == next->clock.next_due_ns && c.turn < next->turn)) {
        next = &c;
      }
    }
    if (closed) {
      t0 = run_downstream(t0);
      queues.publish_depths();
      continue;
    }
    if (!next) {
      control.fail(stalled());
      continue;
    }
    Source& source = *next;
    RtNode& src = *source.n;
    SourceClock& clock = source.clock;
    clock.follow(source_fps(g, src), now);  // a live max_fps
    if (clock.period_ns > 0) {
      std::int64_t due = clock.take_due(now);
      if (due > now) {
        bool woke = control.sleep_until(due);
        t0 = CycleClock::now();
        if (!woke) continue;
        now = steady.at(t0);
      }
    } else {
      // Due again at once. Not before the last unpaced tick, even where re-anchoring the
      // clock moved `now` back by a few ns: ties go to the least recent, so turns hold.
      clock.next_due_ns = unpaced_due = std::max(now, unpaced_due);
    }
    source.turn = ++turns;
    begin_tick(src, clock, now, latest[source.index], queues);
    bool failed = false;  // a source's error stops the run (or, with skip, the tick is lost)
    std::uint64_t t1 = run_call(g, src, source.index, thread, steady, control, t0, push, failed);
    if (src.ctx->end_of_stream_requested()) close_source(source);
    t0 = run_downstream(t1);
    queues.publish_depths();
  }
  // Whatever is still queued (sets that never matched, or what an abort left) is dropped and
  // counted, and so is the part of a set that was staged but never completed; the deepest
  // each queue was is published now, as the pipelined executor does.
  for (EdgeState& s : queues.e) {
    s.in->dropped += s.q.size();
    if (s.q.max_size() > s.in->max_depth) s.in->max_depth = s.q.max_size();
    s.in->depth = 0;
  }
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    for (std::size_t k = 0; k < staged[i].size(); ++k) {
      if (!staged[i][k]) continue;
      staged[i][k] = Packet{};
      ++g.nodes[i].stats.inputs[k].dropped;
    }
  }
  control.set_abort_hook({});
  thread.leave();
  RunResult r;
  r.wall_ns = now_ns() - t_start;
  return r;
}

class Sequential final : public Executor {
 public:
  // One thread runs every node: the monitor splits its CPU time by wall time per node.
  void plan_threads(RtGraph& g) override {
    auto& t = g.threads.emplace_back();
    t.size_for(g.nodes.size());
    for (std::size_t i = 0; i < g.nodes.size(); ++i) t.nodes.push_back(i);
  }
  RunResult run(RtGraph& g, RunControl& control, const RunOptions& options) override {
    return run_sequential(g, control, options);
  }
};

}  // namespace

std::unique_ptr<Executor> make_sequential() { return std::make_unique<Sequential>(); }

}  // namespace kestrel::detail
