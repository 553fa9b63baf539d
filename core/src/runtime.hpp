// The wired graph the executors run, and the pieces every executor shares: above all the one
// call path (form the input set, call, account, deliver) that all of them take.
#pragma once

#include <time.h>

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <type_traits>
#include <vector>

#include "context_access.hpp"
#include "cycle_clock.hpp"
#include "kestrel/context.hpp"
#include "kestrel/graph.hpp"
#include "kestrel/node.hpp"
#include "kestrel/pipeline.hpp"
#include "kestrel/registry.hpp"
#include "kestrel/stats.hpp"
#include "memory.hpp"

namespace kestrel::detail {

struct RtEdge {
  std::size_t from, from_port, to, to_port;
  std::size_t capacity;
  Policy policy;
  Sync sync;
  bool back_edge;
};

/// A counter with one writer (the node's thread) and any number of readers (the monitor):
/// a relaxed load and store, not a locked read-modify-write.
struct Counter {
  std::atomic<std::uint64_t> v{0};
  Counter& operator++() { return *this += 1; }
  Counter& operator+=(std::uint64_t d) {
    v.store(v.load(std::memory_order_relaxed) + d, std::memory_order_relaxed);
    return *this;
  }
  /// += whose store releases: a reader that acquires the new total sees the writes before it.
  void add_release(std::uint64_t d) {
    v.store(v.load(std::memory_order_relaxed) + d, std::memory_order_release);
  }
  Counter& operator=(std::uint64_t x) {
    v.store(x, std::memory_order_relaxed);
    return *this;
  }
  operator std::uint64_t() const { return v.load(std::memory_order_relaxed); }
  // No narrowing read: `c ? counter : 0` would otherwise be an int, and a total past 2^31
  // wrap (it once did, in the monitor's CPU split). Read as uint64_t, then convert.
  template <class T>
    requires(std::is_integral_v<T> && !std::is_same_v<T, std::uint64_t>)
  operator T() const = delete;
};

struct LiveInput {
  Counter received, dropped, max_depth;
  Counter depth;  // now, as the executor last published it (the monitor reads it)
};

/// What the executors count while a run goes on; NodeStats is made from it at the end.
struct LiveStats {
  Counter calls, packets_out, errors;
  Counter wait_ns, blocked_ns, queued_ns;
  std::deque<LiveInput> inputs;
  Histogram wall_ns, latency_ns;
  /// Time spent in process calls: the sum of the wall times, not a counter of its own.
  std::uint64_t run_ns() const { return wall_ns.sum(); }
};

/// Steady-clock nanoseconds from cycle-counter reads, re-anchored every 10 ms so that the
/// two clocks cannot drift apart: latency from a capture time costs no extra clock read.
class SteadyFromCycles {
 public:
  std::int64_t at(std::uint64_t cycles) {
    std::uint64_t since = CycleClock::to_ns(cycles - base_cycles_);
    if (base_ns_ == 0 || since > 10'000'000) {
      base_cycles_ = CycleClock::now();
      base_ns_ = now_ns();
      return base_ns_;
    }
    return base_ns_ + static_cast<std::int64_t>(since);
  }

 private:
  std::int64_t base_ns_ = 0;
  std::uint64_t base_cycles_ = 0;
};

/// One process call, for --trace.
struct TraceEvent {
  std::uint32_t node;
  std::int64_t start_ns;
  std::uint64_t dur_ns;
};
inline constexpr std::size_t kMaxTraceEvents = 2'000'000;  // per thread, ~48 MB at most

/// Latency from `capture_ns` to `end_ns`; 0 where clock re-anchoring put the end a few ns
/// before the capture.
inline std::uint64_t latency_ns(std::int64_t end_ns, std::int64_t capture_ns) {
  return end_ns > capture_ns ? static_cast<std::uint64_t>(end_ns - capture_ns) : 0;
}

/// A thread that runs nodes, so the monitor can sample its CPU clock while it lives.
struct ThreadSlot {
  std::vector<TraceEvent> events;  // written by the thread, read after it ended
  void trace(bool on, std::uint32_t node, std::int64_t start_ns, std::uint64_t dur_ns) {
    if (!on || events.size() >= kMaxTraceEvents) return;
    // Re-anchoring the cycle clock can move a start back by a few ns: keep calls in order.
    if (!events.empty()) {
      std::int64_t last_end = events.back().start_ns + std::int64_t(events.back().dur_ns);
      if (start_ns < last_end) {
        dur_ns -= std::min<std::uint64_t>(dur_ns, std::uint64_t(last_end - start_ns));
        start_ns = last_end;
      }
    }
    events.push_back({node, start_ns, dur_ns});
  }
  std::mutex mu;
  clockid_t clock{};
  bool alive = false;
  std::int64_t start_cpu_ns = 0, last_cpu_ns = 0;
  std::vector<std::size_t> nodes;
  /// Wall time of each node's calls on this thread (indexed by node, sized for the graph):
  /// the monitor splits the thread's CPU time between its nodes by these, so a node's CPU is
  /// its own even where several threads run it.
  std::unique_ptr<Counter[]> node_run_ns;
  void size_for(std::size_t n_nodes) { node_run_ns = std::make_unique<Counter[]>(n_nodes); }
  /// The call under way on this thread (kNoCall: none) and its start in cycles, so that a
  /// sample taken during a long call gives its node the call's wall time so far rather than
  /// leaving the thread's CPU meanwhile to the nodes whose calls ended in the interval.
  static constexpr std::uint32_t kNoCall = ~std::uint32_t(0);
  std::atomic<std::uint64_t> call_t0{0};
  std::atomic<std::uint32_t> call_node{kNoCall};
  void begin_call(std::size_t index, std::uint64_t t0) {
    call_t0.store(t0, std::memory_order_relaxed);
    call_node.store(static_cast<std::uint32_t>(index), std::memory_order_release);
  }
  /// Wall time of each of `nodes` on this thread so far (node_run_ns[nodes[j]] as out[j]),
  /// the call under way counted up to `now_cycles`; any thread.
  void run_ns(std::uint64_t now_cycles, std::vector<std::uint64_t>& out) const;
  /// Called on the thread itself.
  void enter();
  void leave();
  /// CPU time used since enter(); from any thread.
  std::int64_t cpu_ns();
};

/// Adds to `out[nodes[j]]` its part of `cpu` ns that a thread spent running `nodes`, in
/// proportion to `run[j]`, node j's wall time on that thread over the same span (all of it to
/// a thread's only node).
void split_thread_cpu(double cpu, const std::vector<std::size_t>& nodes,
                      const std::vector<double>& run, std::vector<double>& out);

/// What one start() or stop() call of a node cost: wall and CPU time of the thread that made
/// it (its CPU clock is read once each side: these run once a run) and what the node
/// allocated meanwhile. Written once the call returns.
struct LivePhase {
  Counter wall_ns, cpu_ns, alloc_bytes, alloc_count;
  Counter helper_cpu_ns;  // the part of cpu_ns that OpenCV's workers spent (cv_parallel.cpp)
  std::int64_t begin_ns = 0;  // steady clock, for the trace; 0: not called
};

/// A node's params as live changes leave them. `accepted` has every change Pipeline::set_param
/// took (queued or applied), `applied` what the node was last configured with; `queued` the
/// changes apply_live has still to make, in order.
struct LiveParams {
  struct Queued {
    std::string param;
    nlohmann::json from, to;
  };
  std::mutex mu;
  nlohmann::json accepted, applied;
  double max_fps_accepted = 0;
  std::vector<Queued> queued;
  std::vector<ParamChange> done;
  std::vector<std::string> live;  // the names that may change: the live params, max_fps
};

struct RtNode {
  std::string id, type;
  std::shared_ptr<Node> node;
  std::unique_ptr<Context> ctx;
  std::vector<int> input_edge;                      // per input port; -1 when unwired
  std::vector<std::size_t> match_inputs;            // wired ports that gate a set
  std::vector<std::size_t> latest_inputs;           // wired ports read as their newest value
  std::vector<std::vector<std::size_t>> out_edges;  // per output port
  std::vector<std::vector<TapFn>> taps;             // per output port
  /// The common case, resolved once wiring is done (see cache_single_input): one matched
  /// input and no latest ones. Its edge, port and counters.
  struct SingleInput {
    std::size_t edge = 0, port = 0;
    LiveInput* stats = nullptr;
  };
  std::optional<SingleInput> single;
  bool source = false;
  /// Declared in its Spec: calls may overlap (the pool executor runs them on several workers).
  bool reentrant = false;
  /// Atomic: a live change (apply_live) may write it while the pool's lock holder reads it.
  std::atomic<double> max_fps{0};
  /// A live change waits in `live` to be applied before the node's next call.
  std::atomic<bool> live_pending{false};
  std::unique_ptr<LiveParams> live;
  OnError on_error = OnError::kStop;
  bool started = false;
  std::uint32_t mem_tag = 0;
  LiveStats stats;
  LivePhase start_phase, stop_phase;
};

/// The thread that calls start() and stop() (Pipeline::run's caller): the node in a call now
/// and the CPU time the call has taken so far, so that the monitor attributes a long stop()
/// (a model fitted at the end of the run) while it runs, not only once it returned.
class LifecycleThread {
 public:
  /// On the calling thread, around a call of node `index` measured into `phase`.
  void begin(std::size_t index, std::uint32_t mem_tag);
  void end(LivePhase& phase, std::int64_t wall_ns, std::uint64_t alloc_bytes,
           std::uint64_t alloc_count);
  /// Each node's start() + stop() CPU time so far, a call under way included, and the part of
  /// it that OpenCV's workers spent (`helper`, which the node's tag also counts); any thread.
  void cpu_ns(const std::deque<RtNode>& nodes, std::vector<std::int64_t>& out,
              std::vector<std::int64_t>& helper);

 private:
  std::mutex mu_;
  clockid_t clock_{};
  long node_ = -1;
  std::uint32_t tag_ = 0;
  std::int64_t cpu0_ = 0;
  std::uint64_t helper0_ = 0;
};

/// Fills RtNode::single where the node has exactly one matched input and no latest ones.
void cache_single_input(RtNode& n);

struct RtGraph {
  std::deque<RtNode> nodes;
  std::vector<RtEdge> edges;
  std::vector<std::size_t> order;  // topological, back edges ignored
  ExecutorDecl executor;
  std::deque<ThreadSlot> threads;  // filled before the executor's threads start
  bool accounting = true;
  bool trace = false;
  LifecycleThread lifecycle;
  std::int64_t t0_ns = 0;  // steady clock at the first start(), for ParamChange::t_s
};

/// Per node so far: `helper`, the CPU that OpenCV's workers spent in its process calls (its
/// tag's helper CPU less the part spent in its start() and stop()), and `lifecycle`, its
/// start() + stop() CPU (LifecycleThread::cpu_ns). The tags are read first: a start() or
/// stop() region that ends in between is then short here, made up later, never counted twice.
void process_helper_cpu(RtGraph& g, std::vector<std::int64_t>& helper,
                        std::vector<std::int64_t>& lifecycle);

/// Stop requests, paced sleeps and the first error, shared by every thread of a run.
///
/// Two ways to stop: request_stop() stops the sources and lets what is queued drain;
/// request_abort() (a second signal) also makes every node stop taking input sets, so that
/// queued packets are discarded and counted as dropped. Either way every started node is
/// still stopped, and the run returns.
class RunControl {
 public:
  bool stopping() const { return stop_.load(std::memory_order_acquire); }
  void request_stop();
  /// Stops now: implies request_stop, and calls the executor's wake-up hook.
  void request_abort();
  /// Relaxed: checked once per hop, where a late answer costs one more call at most.
  bool aborting() const { return abort_.load(std::memory_order_relaxed); }
  /// Sequentially consistent, for the ready condition of a worker that may go to sleep: with
  /// the store in request_abort and the sleeper's announcement, no wake-up is lost.
  bool aborting_seq_cst() const { return abort_.load(std::memory_order_seq_cst); }
  /// Called (under a lock, from the aborting thread) by request_abort, to wake the executor's
  /// sleeping threads; cleared with an empty function before what it touches goes away.
  void set_abort_hook(std::function<void()> hook);
  /// As the abort hook, called by every stop request (and so by fail and request_abort): a
  /// worker asleep without a deadline sees a stop at once. It may be called from inside the
  /// executor's own bookkeeping (a tap that throws): it must not take the executor's locks.
  void set_stop_hook(std::function<void()> hook);
  /// Sleeps until `deadline_ns` (steady clock); false when a stop came first.
  bool sleep_until(std::int64_t deadline_ns);
  /// Records a failure (the first one wins) and stops the run.
  void fail(const std::string& message);
  std::string error() const;
  bool requested() const { return requested_.load(std::memory_order_acquire); }
  void mark_requested() { requested_.store(true, std::memory_order_release); }

 private:
  std::atomic<bool> stop_{false}, requested_{false}, abort_{false};
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::string error_;
  std::function<void()> abort_hook_, stop_hook_;
};

/// The rate a source is paced at: its own max_fps, else the executor's (0: unpaced).
struct RtGraph;
double source_fps(const RtGraph& g, const RtNode& n);

/// Source ticks: when the next one is due, and whether limits end the stream.
struct SourceClock {
  std::int64_t period_ns = 0, next_due_ns = 0, end_ns = 0;
  std::uint64_t ticks = 0, max_ticks = 0;
  double fps = 0;
  SourceClock(double max_fps, const RunOptions& options, std::int64_t start_ns);
  /// Takes a rate changed while running (a live max_fps) from the next tick on.
  void follow(double max_fps, std::int64_t now) {
    if (max_fps == fps) return;
    fps = max_fps;
    period_ns = max_fps > 0 ? static_cast<std::int64_t>(1e9 / max_fps) : 0;
    next_due_ns = std::min(next_due_ns, now + period_ns);
  }
  /// With a duration, a paced source whose next tick falls at or past the end has ended:
  /// it does not sleep to tick once more after it.
  bool limits_reached(std::int64_t now) const {
    return (max_ticks && ticks >= max_ticks) || (end_ns && std::max(now, next_due_ns) >= end_ns);
  }
  /// The due time of this tick; advances the schedule without bursting after a stall.
  std::int64_t take_due(std::int64_t now);
};

// ---- The call path ------------------------------------------------------------------------
//
// Every executor runs a call in the same steps, so that accounting cannot differ between
// them:
//   1. form_set (or begin_tick for a source) puts the input set in the node's context;
//   2. call_process calls the node, its allocations debited to it;
//   3. account_call counts the call and records its wall time (on the node and on the thread
//      that ran it), its latency and its trace event;
//   4. finish_call clears the inputs and delivers what the node emitted, or reports the error.
// run_call chains 2-4 for executors in which one thread owns the node. The pool holds its
// lock around 1, 3 and 4 and not around 2: a reentrant node's calls overlap, and its
// counters have one writer at a time.

/// Reports what a failed process call threw (node id, type, seq) and honours on_error.
void process_failed(RtNode& n, Context& ctx, RunControl& control, const std::exception& e);

/// Calls process on `ctx` (the node's context, or under the pool one of a reentrant node's
/// sibling contexts), catching what it throws, with allocations debited to the node; false
/// when the call failed. Inline: it runs on every hop.
inline bool call_process(RtNode& n, Context& ctx, RunControl& control) {
  mem::TagScope tag(n.mem_tag);
  try {
    n.node->process(ctx);
    return true;
  } catch (const std::exception& e) {
    process_failed(n, ctx, control, e);
    return false;
  }
}

/// Calls the taps of output `port` of `n`; a tap that throws stops the run, naming it.
void call_taps(RtNode& n, std::size_t port, const Packet& packet, RunControl& control);

/// Hands what the node emitted on `ctx` to its taps and to `push(edge, packet)`.
template <class Push>
[[gnu::always_inline]] inline void deliver(RtNode& n, Context& ctx, RunControl& control,
                                           Push&& push) {
  auto& emitted = ContextAccess::emitted(ctx);
  for (auto& [port, packet] : emitted) {
    ++n.stats.packets_out;
    if (!n.taps[port].empty()) call_taps(n, port, packet, control);
    const auto& edges = n.out_edges[port];
    for (std::size_t k = 0; k < edges.size(); ++k) {
      if (k + 1 < edges.size())
        push(edges[k], Packet(packet));
      else
        push(edges[k], std::move(packet));
    }
  }
  emitted.clear();
}

/// Records a process call of node `n` (index `index`) on `ctx` that started at cycle `t0`
/// and ended at `t1`, run by `thread`: the call, its wall time (and with it run time) always;
/// with accounting the latency from the capture time of the header it processed, and the
/// trace event. No clock is read here.
[[gnu::always_inline]] inline void account_call(const RtGraph& g, RtNode& n, std::size_t index,
                                                const Context& ctx, ThreadSlot& thread,
                                                SteadyFromCycles& steady, std::uint64_t t0,
                                                std::uint64_t t1) {
  ++n.stats.calls;
  std::uint64_t dt = CycleClock::to_ns(t1 - t0);
  n.stats.wall_ns.record(dt);
  // The call is over before its time is in: a sample that reads the new total sees it over
  // and does not count it twice.
  thread.call_node.store(ThreadSlot::kNoCall, std::memory_order_relaxed);
  thread.node_run_ns[index].add_release(dt);
  if (!g.accounting) return;
  std::int64_t end = steady.at(t1);
  n.stats.latency_ns.record(latency_ns(end, ctx.header().capture_ns));
  thread.trace(g.trace, static_cast<std::uint32_t>(index), end - std::int64_t(dt), dt);
}

/// After the call: clears the inputs and delivers what the node emitted when it returned.
/// True when it threw and its on_error is stop: the node then drains its inputs without
/// processing them (the run is stopping).
template <class Push>
[[gnu::always_inline]] inline bool finish_call(RtNode& n, Context& ctx, bool ok,
                                               RunControl& control, Push&& push) {
  ContextAccess::clear_inputs(ctx);
  if (ok) {
    deliver(n, ctx, control, push);
    return false;
  }
  return n.on_error == OnError::kStop;
}

/// Applies the live changes queued for `n` (configure with the new params, max_fps), before
/// the call on `ctx` whose input set (or tick) is formed. The caller guarantees that no call
/// of the node is under way.
void apply_live(const RtGraph& g, RtNode& n, const Context& ctx);

/// Steps 2-4 on the node's own context, for a call that starts at cycle `t0`; returns the
/// cycle count at its end. Sets `failed` as finish_call says.
template <class Push>
[[gnu::always_inline]] inline std::uint64_t run_call(const RtGraph& g, RtNode& n, std::size_t index,
                                                     ThreadSlot& thread, SteadyFromCycles& steady,
                                                     RunControl& control, std::uint64_t t0,
                                                     Push&& push, bool& failed) {
  if (n.live_pending.load(std::memory_order_acquire)) [[unlikely]]
    apply_live(g, n, *n.ctx);
  thread.begin_call(index, t0);
  bool ok = call_process(n, *n.ctx, control);
  std::uint64_t t1 = CycleClock::now();
  account_call(g, n, index, *n.ctx, thread, steady, t0, t1);
  if (finish_call(n, *n.ctx, ok, control, push)) failed = true;
  return t1;
}

enum class SetState { kReady, kWaiting, kExhausted };

/// Forms the next input set of `n` from its queues: inputs of `sync: match` must agree on
/// the source sequence number (older packets are dropped and counted), `latest` inputs take
/// their newest value. The set goes into `ctx`: the node's context, or under the pool one of
/// a reentrant node's sibling contexts. `q` provides pop(edge, Packet&), finished(edge) and
/// queued(edge): what is known to wait on the edge after a pop, for Context::queued().
template <class Queues>
SetState form_set(RtNode& n, Context& ctx, std::vector<Packet>& staged, std::vector<Packet>& latest,
                  Queues& q) {
  if (n.single) {  // the common case, direct
    const RtNode::SingleInput& in = *n.single;
    Packet& slot = ContextAccess::input(ctx, in.port);
    if (!q.pop(in.edge, slot))
      return q.finished(in.edge) ? SetState::kExhausted : SetState::kWaiting;
    ++in.stats->received;
    // A reentrant node's calls may take the waiting sets side by side: none is promised.
    ContextAccess::begin(ctx, slot.header, n.reentrant ? 0 : q.queued(in.edge));
    return SetState::kReady;
  }
  for (;;) {
    // Stage what every input has, not only up to the first empty one: a waiting worker wakes
    // when any unstaged input has a packet, so each wake-up must take it, or the worker would
    // spin while a later input's packet waits for an earlier input's.
    bool missing = false;
    for (std::size_t i : n.match_inputs) {
      if (staged[i]) continue;
      auto e = static_cast<std::size_t>(n.input_edge[i]);
      if (q.pop(e, staged[i])) {
        ++n.stats.inputs[i].received;
        continue;
      }
      if (!q.finished(e)) {
        missing = true;
        continue;
      }
      // An input that will never deliver again: no set can be formed any more.
      for (std::size_t j : n.match_inputs) {
        if (staged[j]) {
          staged[j] = Packet{};
          ++n.stats.inputs[j].dropped;
        }
      }
      return SetState::kExhausted;
    }
    if (missing) return SetState::kWaiting;
    std::uint64_t newest = 0;
    for (std::size_t i : n.match_inputs) newest = std::max(newest, staged[i].header.seq);
    bool dropped = false;
    for (std::size_t i : n.match_inputs) {
      if (staged[i].header.seq < newest) {
        staged[i] = Packet{};
        ++n.stats.inputs[i].dropped;
        dropped = true;
      }
    }
    if (dropped) continue;
    // Complete sets behind this one: unknown with several matched inputs (the packets queued
    // on each may not pair up) or for a reentrant node, so none are claimed; one input's
    // queue otherwise.
    const std::size_t queued =
        n.match_inputs.size() == 1 && !n.reentrant
            ? q.queued(static_cast<std::size_t>(n.input_edge[n.match_inputs.front()]))
            : 0;
    ContextAccess::begin(ctx, staged[n.match_inputs.front()].header, queued);
    for (std::size_t i : n.match_inputs) ContextAccess::input(ctx, i) = std::move(staged[i]);
    for (std::size_t i : n.latest_inputs) {
      auto e = static_cast<std::size_t>(n.input_edge[i]);
      Packet p;
      while (q.pop(e, p)) {
        ++n.stats.inputs[i].received;
        latest[i] = std::move(p);
      }
      ContextAccess::input(ctx, i) = latest[i];
    }
    return SetState::kReady;
  }
}

/// Reads the newest value of each back-edge (latest) input of a source before its tick.
template <class Queues>
void refresh_latest(RtNode& n, std::vector<Packet>& latest, Queues& q) {
  for (std::size_t i : n.latest_inputs) {
    auto e = static_cast<std::size_t>(n.input_edge[i]);
    Packet p;
    while (q.pop(e, p)) {
      ++n.stats.inputs[i].received;
      latest[i] = std::move(p);
    }
    ContextAccess::input(*n.ctx, i) = latest[i];
  }
}

/// Step 1 for a source: the tick's header (sequence number, capture time `now`) and the
/// newest value of each back-edge input, in the source's context.
template <class Queues>
void begin_tick(RtNode& n, SourceClock& clock, std::int64_t now, std::vector<Packet>& latest,
                Queues& q) {
  ContextAccess::begin(*n.ctx, PacketHeader{clock.ticks, now});
  refresh_latest(n, latest, q);
  ++clock.ticks;
}

/// Why a run cannot go on: every source is held back by a full `block` queue (`full`:
/// edges and how many they hold) that no node can take from.
std::string stall_message(const RtGraph& g, const char* executor,
                          const std::vector<std::pair<std::size_t, std::size_t>>& full);

/// Calls start on every node in order; on failure stops those started and returns false.
bool start_nodes(RtGraph& g, RunControl& control);
/// Calls stop on every started node, in topological order.
void stop_nodes(RtGraph& g, RunControl& control);

}  // namespace kestrel::detail
