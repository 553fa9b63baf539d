// The pool executor: a fixed set of workers (by default the cores this process may use) run
// node calls as tasks once their inputs are ready, several frames in flight, as MediaPipe's
// thread pool or Holoscan's multi-thread scheduler do. One graph then uses every core of a
// 2-4 core board without a thread per node.
//
// Scheduling. One lock guards the queues and the task states; a worker holds it to take a
// task (form its input set), and again to account and deliver the call, never during the call.
// Ready nodes wait in a heap ordered by topological rank, downstream first, so a frame runs to
// the end before a new one is started and the frames in flight stay few; ready sources wait
// behind them in a FIFO, so unpaced sources take turns. A node's calls never overlap unless
// its Spec declares it reentrant: then each overlapping call has its own context (a sibling
// of the node's), and the calls deliver in the order their sets were taken, so per-edge order
// holds. Queues, back-pressure (a node whose output `block` queue is full is not run), `latest`
// drops, `sync` matching, back edges, on_error, drain and close are the sequential executor's,
// through the same call path (runtime.hpp).
//
// Idle workers. A worker with nothing to do spins for `spin_us` and then sleeps on its
// doorbell (a futex); the one that holds the earliest paced source's next tick sleeps until
// then. A worker that takes a task and leaves more ready wakes one sleeper. So a capped run's
// CPU share follows its frame rate, as with the other executors.
#include <spdlog/spdlog.h>

#include <algorithm>
#include <deque>
#include <mutex>
#include <thread>

#if defined(__linux__)
#include <sys/prctl.h>
#endif

#include "cycle_clock.hpp"
#include "doorbell.hpp"
#include "executor.hpp"
#include "kestrel/clock.hpp"
#include "local_queue.hpp"
#include "runtime.hpp"

namespace kestrel::detail {

namespace {

struct Edge {
  LocalQueue q;
  LiveInput* in;
  std::size_t producer, consumer;
  bool closed = false;
};

// A node as the pool schedules it. Everything here is guarded by the pool's lock.
struct Task {
  std::size_t index = 0, rank = 0;
  RtNode* n = nullptr;
  bool queued = false;     // in the ready heap or the source FIFO
  bool done = false;       // finished: outputs closed, inputs released
  bool exhausted = false;  // can form no more sets; done once its calls have delivered
  bool failed = false;     // threw under on_error stop: drains its inputs without calls
  bool timed = false;      // a paced source waiting for its next tick
  unsigned running = 0;
  std::vector<Packet> staged, latest;
  std::vector<Context*> free_ctx;  // contexts not in a call
  std::vector<std::unique_ptr<Context>> siblings;
  // Calls deliver in the order their sets were taken: a call that ends before an earlier one
  // waits in `parked` with its context.
  std::uint64_t next_ticket = 0, next_out = 0;
  struct Parked {
    std::uint64_t ticket;
    Context* ctx;
    bool ok;
  };
  std::vector<Parked> parked;
  std::optional<SourceClock> clock;  // sources only
  // Where the node's time goes between calls: waiting for input (or a paced source for its
  // tick), held back by a full output queue, or ready and waiting for a worker. The phase
  // changes under the lock; each change charges the time since the last one.
  enum class Phase { kIdle, kBlocked, kQueued, kRunning, kDone };
  Phase phase = Phase::kIdle;
  std::uint64_t phase_since = 0;  // cycles
  bool blocked = false;           // has input (maybe part of a set) or a tick; an output is full
  // The length of its recent calls, cycles (a running mean, 1/8 the newest); 0: none yet.
  std::uint64_t call_cycles = 0;
};

struct PoolWorker {
  Doorbell bell;
  std::atomic<bool> wanted{false};  // a waker's message: look for work
  bool listed = false;              // in Pool::sleepers_ (under the lock)
  ThreadSlot* slot = nullptr;
  SteadyFromCycles steady;
  void wake() {
    wanted.store(true, std::memory_order_seq_cst);
    bell.ring();
  }
};

class Pool final : public Executor {
 public:
  void plan_threads(RtGraph& g) override {
    workers_n_ = g.executor.threads > 0 ? g.executor.threads : usable_cores();
    for (std::size_t k = 0; k < workers_n_; ++k) {
      auto& t = g.threads.emplace_back();
      t.size_for(g.nodes.size());
      for (std::size_t i = 0; i < g.nodes.size(); ++i) t.nodes.push_back(i);
    }
  }
  RunResult run(RtGraph& g, RunControl& control, const RunOptions& options) override;

 private:
  // The form_set / begin_tick view of the queues; depths are published as they change.
  struct Queues {
    Pool& p;
    bool pop(std::size_t e, Packet& out) {
      Edge& ed = p.edges_[e];
      if (!ed.q.pop(out)) return false;
      ed.in->depth = ed.q.size();
      return true;
    }
    bool finished(std::size_t e) const { return p.edges_[e].closed && p.edges_[e].q.size() == 0; }
    std::size_t queued(std::size_t e) const { return p.edges_[e].q.size(); }
  };

  enum class Verdict { kRun, kBlocked, kNo };

  void work(PoolWorker& w);
  Verdict verdict(const Task& t) const;
  bool can_run(const Task& t) const { return verdict(t) == Verdict::kRun; }
  void evaluate(Task& t);
  void settle(Task& t);
  void charge(Task& t, std::uint64_t now);
  void evaluate_neighbours(const Task& t);
  void push(std::size_t e, Packet&& p);
  void complete(Task& t, Context* ctx, bool ok, std::uint64_t ticket);
  void finish(Task& t);
  void release_timers(std::int64_t now);
  std::int64_t earliest_timer() const;
  // Whether a worker about to run a call of `t` is expected back well before the earliest
  // paced tick: twice the node's running-mean call length, and kDeliverySlackNs for the
  // delivery after it, from now. A node with no call yet is not.
  bool back_before_tick(const Task& t) const;
  static constexpr std::int64_t kDeliverySlackNs = 50'000;
  static constexpr std::uint64_t kMaxCallEstimateNs = 1'000'000'000;
  void wake_one();
  void wake_all();
  void wake(PoolWorker& w);
  bool halted() const { return halt_ || control_->aborting(); }
  std::string stall() const;

  RtGraph* g_ = nullptr;
  RunControl* control_ = nullptr;
  std::size_t workers_n_ = 1;
  std::int64_t spin_ns_ = 0;
  std::mutex mu_;
  std::vector<Edge> edges_;
  std::vector<Task> tasks_;           // by node index
  std::vector<std::size_t> by_rank_;  // node index by topological rank
  std::vector<std::size_t> heap_;     // ranks of ready downstream nodes, highest on top
  std::deque<std::size_t> ready_sources_;
  std::vector<std::size_t> sources_;
  std::vector<PoolWorker*> sleepers_;
  std::deque<PoolWorker> workers_;
  std::size_t done_ = 0, running_ = 0, timed_ = 0;
  // The worker asleep until the earliest paced tick, and that tick's time.
  PoolWorker* keeper_ = nullptr;
  std::int64_t keeper_deadline_ = 0;
  bool stop_seen_ = false, halt_ = false;
};

Pool::Verdict Pool::verdict(const Task& t) const {
  if (t.done || t.exhausted) return Verdict::kNo;
  const RtNode& n = *t.n;
  // A live change waits for the calls under way to end: it is applied between calls.
  if (t.running > 0 && (n.source || !n.reentrant || n.live_pending.load(std::memory_order_acquire)))
    return Verdict::kNo;
  if (t.free_ctx.empty()) return Verdict::kNo;  // every context is in a call or waits to deliver
  bool work = false;
  if (n.source) {
    work = !t.timed;
  } else {
    for (std::size_t port : n.match_inputs) {
      const Edge& e = edges_[static_cast<std::size_t>(n.input_edge[port])];
      if (e.q.size() > 0 || e.closed) {
        work = true;
        break;
      }
    }
  }
  if (!work) return Verdict::kNo;
  for (const auto& out : n.out_edges) {
    for (std::size_t e : out) {
      if (edges_[e].q.full()) return Verdict::kBlocked;  // back-pressure: its consumer is behind
    }
  }
  return Verdict::kRun;
}

void Pool::evaluate(Task& t) {
  if (t.queued) {
    settle(t);  // a reentrant node's last running call may just have ended
    return;
  }
  Verdict v = verdict(t);
  t.blocked = v == Verdict::kBlocked;
  if (v == Verdict::kRun) {
    t.queued = true;
    if (t.n->source) {
      ready_sources_.push_back(t.index);
    } else {
      heap_.push_back(t.rank);
      std::push_heap(heap_.begin(), heap_.end());
    }
  }
  settle(t);
}

void Pool::settle(Task& t) {
  using P = Task::Phase;
  P now = t.done          ? P::kDone
          : t.running > 0 ? P::kRunning
          : t.queued      ? P::kQueued
          : t.blocked     ? P::kBlocked
                          : P::kIdle;
  if (now == t.phase) return;
  std::uint64_t c = CycleClock::now();
  charge(t, c);
  t.phase = now;
  t.phase_since = c;
}

void Pool::charge(Task& t, std::uint64_t now) {
  // Two workers' cycle counters may disagree by a few cycles (or more on a VM): a change read
  // on one worker just after one read on another must not wrap to 2^64.
  std::uint64_t ns = now > t.phase_since ? CycleClock::to_ns(now - t.phase_since) : 0;
  LiveStats& s = t.n->stats;
  switch (t.phase) {
    case Task::Phase::kIdle:
      s.wait_ns += ns;
      break;
    case Task::Phase::kBlocked:
      s.blocked_ns += ns;
      break;
    case Task::Phase::kQueued:
      s.queued_ns += ns;
      break;
    case Task::Phase::kRunning:
    case Task::Phase::kDone:
      break;
  }
}

// After a node took a set, delivered or finished: its consumers may have a set, its
// producers room.
void Pool::evaluate_neighbours(const Task& t) {
  for (const auto& out : t.n->out_edges) {
    for (std::size_t e : out) evaluate(tasks_[edges_[e].consumer]);
  }
  for (int e : t.n->input_edge) {
    if (e >= 0) evaluate(tasks_[edges_[static_cast<std::size_t>(e)].producer]);
  }
}

void Pool::push(std::size_t e, Packet&& p) {
  Edge& ed = edges_[e];
  if (ed.q.push(std::move(p)) == Pushed::kDropped) ++ed.in->dropped;
  ed.in->depth = ed.q.size();
}

// Under the lock, once a call returned: delivers it and every later call of the node that
// ended before it, in the order their sets were taken.
void Pool::complete(Task& t, Context* ctx, bool ok, std::uint64_t ticket) {
  auto push = [this](std::size_t e, Packet&& p) { this->push(e, std::move(p)); };
  if (ticket != t.next_out) {
    t.parked.push_back({ticket, ctx, ok});
    return;
  }
  for (;;) {
    if (finish_call(*t.n, *ctx, ok, *control_, push)) t.failed = true;
    t.free_ctx.push_back(ctx);
    ++t.next_out;
    auto next = std::find_if(t.parked.begin(), t.parked.end(),
                             [&](const Task::Parked& c) { return c.ticket == t.next_out; });
    if (next == t.parked.end()) return;
    ctx = next->ctx;
    ok = next->ok;
    t.parked.erase(next);
  }
}

// A node that can form no more sets (or a source that ended) closes its outputs, and its
// inputs discard (counted) from now on: nothing is held back by a queue nobody will read.
void Pool::finish(Task& t) {
  t.done = true;
  settle(t);
  if (t.timed) {
    t.timed = false;
    --timed_;
  }
  ++done_;
  for (const auto& out : t.n->out_edges) {
    for (std::size_t e : out) edges_[e].closed = true;
  }
  for (int e : t.n->input_edge) {
    if (e < 0) continue;
    Edge& ed = edges_[static_cast<std::size_t>(e)];
    ed.in->dropped += ed.q.consumer_gone();
    ed.in->depth = 0;
  }
  evaluate_neighbours(t);
  if (done_ == tasks_.size()) wake_all();
}

void Pool::release_timers(std::int64_t now) {
  for (std::size_t s : sources_) {
    Task& t = tasks_[s];
    if (!t.timed || t.clock->next_due_ns > now) continue;
    t.timed = false;
    --timed_;
    evaluate(t);
  }
}

bool Pool::back_before_tick(const Task& t) const {
  if (t.call_cycles == 0) return false;
  const auto call_ns = std::int64_t(std::min<std::uint64_t>(CycleClock::to_ns(t.call_cycles),
                                                            kMaxCallEstimateNs));
  return now_ns() + 2 * call_ns + kDeliverySlackNs < earliest_timer();
}

std::int64_t Pool::earliest_timer() const {
  std::int64_t due = 0;
  for (std::size_t s : sources_) {
    const Task& t = tasks_[s];
    if (t.timed && (due == 0 || t.clock->next_due_ns < due)) due = t.clock->next_due_ns;
  }
  return due;
}

// The most recent sleeper (its caches are the warmest), but not the one keeping time while
// another can come: the keeper would hand its deadline to a sleeper that has none.
void Pool::wake_one() {
  if (sleepers_.empty()) return;
  auto it = sleepers_.end() - 1;
  if (*it == keeper_ && sleepers_.size() > 1) --it;
  PoolWorker* w = *it;
  sleepers_.erase(it);
  w->listed = false;
  w->wake();
}

void Pool::wake(PoolWorker& w) {
  if (!w.listed) return;
  sleepers_.erase(std::find(sleepers_.begin(), sleepers_.end(), &w));
  w.listed = false;
  w.wake();
}

void Pool::wake_all() {
  for (PoolWorker* w : sleepers_) {
    w->listed = false;
    w->wake();
  }
  sleepers_.clear();
}

std::string Pool::stall() const {
  std::vector<std::pair<std::size_t, std::size_t>> full;
  for (std::size_t i = 0; i < edges_.size(); ++i) {
    if (edges_[i].q.full()) full.emplace_back(i, edges_[i].q.size());
  }
  return stall_message(*g_, "pool", full);
}

void Pool::work(PoolWorker& w) {
  RtGraph& g = *g_;
  RunControl& control = *control_;
  w.slot->enter();
  Queues queues{*this};
  Task* again = nullptr;  // a source this worker just ticked and ticks again at once
  std::unique_lock lock(mu_);
  for (;;) {
    if (control.stopping() && !stop_seen_) {
      stop_seen_ = true;  // stop the sources; what is queued drains
      for (std::size_t s : sources_) {
        if (!tasks_[s].done && tasks_[s].running == 0) finish(tasks_[s]);
      }
    }
    if (halted() || done_ == tasks_.size()) {
      wake_all();  // the others see it too, whatever woke this worker
      break;
    }
    if (timed_ > 0) release_timers(now_ns());

    Task* t = nullptr;
    if (again) {
      t = again;
      again = nullptr;
    } else if (!heap_.empty()) {
      std::pop_heap(heap_.begin(), heap_.end());
      t = &tasks_[by_rank_[heap_.back()]];
      heap_.pop_back();
    } else if (!ready_sources_.empty()) {
      t = &tasks_[ready_sources_.front()];
      ready_sources_.pop_front();
    }
    if (!t) {
      if (running_ == 0 && timed_ == 0) {
        // Nothing runs, nothing is ready, no tick is due: only full queues whose consumers
        // wait for a partner that cannot come hold the graph. The pipelined executor would
        // wait forever; the pool ends the run naming them, as the sequential executor does.
        control.fail(stall());
        halt_ = true;
        wake_all();
        break;
      }
      // Sleep: until woken, or (one worker) until the earliest paced tick.
      std::int64_t deadline = 0;
      if (timed_ > 0 && !keeper_) {
        deadline = keeper_deadline_ = earliest_timer();
        keeper_ = &w;
      }
      w.listed = true;
      sleepers_.push_back(&w);
      // Spin only while a call is in flight: its end may bring work within the spin. With
      // none, only a tick or a stop can, and spinning would be CPU that no node used (the
      // monitor would split it between the nodes that ran on this worker).
      const std::int64_t spin = deadline > 0 || running_ == 0 ? 0 : spin_ns_;
      lock.unlock();
      w.bell.wait_until([&] { return w.wanted.load(std::memory_order_seq_cst); }, spin, deadline);
      lock.lock();
      if (keeper_ == &w) keeper_ = nullptr;
      if (w.listed) {
        sleepers_.erase(std::find(sleepers_.begin(), sleepers_.end(), &w));
        w.listed = false;
      }
      // An exchange, not a store: a stop hook's message that came since is either read here
      // (and with it the stop) or left for the next wait to see.
      w.wanted.exchange(false, std::memory_order_acq_rel);
      continue;
    }
    t->queued = false;
    if (!can_run(*t)) {  // its state changed since it was queued
      evaluate(*t);
      continue;
    }
    RtNode& n = *t->n;
    Context* ctx = nullptr;
    std::uint64_t ticket = 0;
    if (n.source) {
      SourceClock& clock = *t->clock;
      std::int64_t now = now_ns();
      if (control.stopping() || clock.limits_reached(now)) {
        finish(*t);
        continue;
      }
      clock.follow(source_fps(g, n), now);  // a live max_fps
      if (clock.period_ns > 0) {
        if (clock.next_due_ns > now) {
          t->timed = true;
          ++timed_;
          settle(*t);
          // A keeper asleep until a later tick wakes to sleep until this one.
          if (keeper_ && clock.next_due_ns < keeper_deadline_) wake(*keeper_);
          continue;
        }
        clock.take_due(now);
      }
      begin_tick(n, clock, now, t->latest, queues);
      ctx = n.ctx.get();
      t->free_ctx.pop_back();
      ticket = t->next_ticket++;
    } else {
      ctx = t->free_ctx.back();
      SetState st = form_set(n, *ctx, t->staged, t->latest, queues);
      while (st == SetState::kReady && t->failed) {  // after a stopping error: drain
        ContextAccess::clear_inputs(*ctx);
        st = form_set(n, *ctx, t->staged, t->latest, queues);
      }
      evaluate_neighbours(*t);  // producers may have room now
      if (st == SetState::kExhausted) {
        t->exhausted = true;
        if (t->running == 0 && t->parked.empty()) finish(*t);
        continue;
      }
      if (st == SetState::kWaiting) {
        settle(*t);
        continue;
      }
      t->free_ctx.pop_back();
      ticket = t->next_ticket++;
    }
    ++t->running;
    ++running_;
    settle(*t);
    // Decided under the lock: with a change pending no other call of the node starts (see
    // can_run) until apply_live has cleared it, so none overlaps the new configure.
    const bool apply = t->running == 1 && n.live_pending.load(std::memory_order_acquire);
    evaluate(*t);  // a reentrant node may take its next set on another worker
    // More is ready: a sleeper takes it. A tick is pending and nobody keeps time (the keeper
    // was woken for work): a sleeper wakes to keep it, unless this worker is expected back
    // well before the tick (see back_before_tick), so that a capped run does not wake a
    // second worker a frame only to keep time. Back in time, this worker releases the tick
    // itself, and a sleeper is woken only if it then has other work. A live change applied
    // before the call is not in the estimate: a sleeper keeps time.
    if (!heap_.empty() || !ready_sources_.empty() ||
        (timed_ > 0 && !keeper_ && !sleepers_.empty() && (apply || !back_before_tick(*t)))) {
      wake_one();
    }
    lock.unlock();

    if (apply) [[unlikely]]
      apply_live(g, n, *ctx);
    // Overlapping calls of a reentrant node debit its memory counters from two workers.
    mem::t_shared = n.reentrant;
    std::uint64_t t0 = CycleClock::now();
    w.slot->begin_call(t->index, t0);
    bool ok = call_process(n, *ctx, control);
    std::uint64_t t1 = CycleClock::now();
    mem::t_shared = false;

    lock.lock();
    const std::uint64_t took = t1 > t0 ? t1 - t0 : 1;  // cores' counters may disagree
    t->call_cycles = t->call_cycles == 0 ? took : t->call_cycles - t->call_cycles / 8 + took / 8;
    account_call(g, n, t->index, *ctx, *w.slot, w.steady, t0, t1);
    --t->running;
    --running_;
    bool ended = n.source && ctx->end_of_stream_requested();
    complete(*t, ctx, ok, ticket);
    if (ended || (t->exhausted && t->running == 0 && t->parked.empty())) {
      if (!t->done) finish(*t);
    } else if (n.source && workers_n_ > 1 && ready_sources_.empty() && can_run(*t)) {
      // A source is the one node of its frames that cannot overlap itself, so it sets the
      // pace: with more than one worker, the worker that ticked it ticks it again while the
      // others take the frame downstream (woken at the pick), rather than leaving it until
      // a worker runs out of downstream work. Held back by a full queue, or with another
      // source waiting its turn, it queues as any node does.
      again = t;
      settle(*t);
      evaluate_neighbours(*t);
    } else {
      evaluate(*t);
      evaluate_neighbours(*t);
    }
  }
  lock.unlock();
  w.slot->leave();
}

RunResult Pool::run(RtGraph& g, RunControl& control, const RunOptions& options) {
  g_ = &g;
  control_ = &control;
  spin_ns_ = static_cast<std::int64_t>(g.executor.spin_us * 1000);
  const std::int64_t t_start = now_ns();
  for (const auto& e : g.edges) {
    edges_.push_back(
        {LocalQueue(e.capacity, e.policy), &g.nodes[e.to].stats.inputs[e.to_port], e.from, e.to});
  }
  tasks_.resize(g.nodes.size());
  by_rank_ = g.order;
  const std::uint64_t c_start = CycleClock::now();
  bool paced = false;
  for (std::size_t r = 0; r < g.order.size(); ++r) {
    std::size_t i = g.order[r];
    Task& t = tasks_[i];
    RtNode& n = g.nodes[i];
    t.index = i;
    t.rank = r;
    t.n = &n;
    t.staged.resize(n.input_edge.size());
    t.latest.resize(n.input_edge.size());
    t.free_ctx.push_back(n.ctx.get());
    t.phase_since = c_start;
    if (n.reentrant && !n.source) {
      // A context per call that may run at once.
      for (std::size_t k = 1; k < workers_n_; ++k) {
        t.siblings.push_back(ContextAccess::make_sibling(*n.ctx));
        t.free_ctx.push_back(t.siblings.back().get());
      }
    }
    if (n.source) {
      t.clock.emplace(source_fps(g, n), options, t_start);
      paced = paced || t.clock->period_ns > 0;
      sources_.push_back(i);
    }
  }
  for (std::size_t k = 0; k < workers_n_; ++k) workers_.emplace_back().slot = &g.threads[k];
  {
    std::lock_guard lock(mu_);
    for (Task& t : tasks_) evaluate(t);
  }
  // A stop (or an abort, or an error) wakes every sleeping worker; lock-free, since a tap
  // that throws requests it from inside the pool's bookkeeping.
  control.set_stop_hook([this] {
    for (PoolWorker& w : workers_) w.wake();
  });
  // Paced ticks are met within a microsecond of their deadline, not up to 50 us late.
  auto punctual = [paced] {
#if defined(__linux__)
    if (paced) prctl(PR_SET_TIMERSLACK, 1000UL, 0UL, 0UL, 0UL);
#else
    (void)paced;
#endif
  };
  // PoolWorker 0 is the calling thread, as under the sequential executor: one thread fewer, and
  // with one worker the pool runs every call where sequential would (the same thread, and so
  // the same malloc arena and the same caches).
  std::vector<std::thread> threads;
  threads.reserve(workers_n_ - 1);
  try {
    for (std::size_t k = 1; k < workers_n_; ++k) {
      threads.emplace_back([this, k, punctual] {
        punctual();
        work(workers_[k]);
      });
    }
    spdlog::info("running {} nodes with the pool executor ({} workers)", g.nodes.size(),
                 workers_n_);
  } catch (const std::exception& e) {  // system_error, or bad_alloc for the thread's state
    // The workers that started stop the sources and drain; the run reports the error.
    control.fail("cannot start pool worker " + std::to_string(threads.size() + 2) + " of " +
                 std::to_string(workers_n_) + ": " + e.what());
  }
#if defined(__linux__)
  const int slack = prctl(PR_GET_TIMERSLACK, 0UL, 0UL, 0UL, 0UL);
#endif
  punctual();
  work(workers_[0]);
#if defined(__linux__)
  if (paced && slack > 0)
    prctl(PR_SET_TIMERSLACK, static_cast<unsigned long>(slack), 0UL, 0UL, 0UL);
#endif
  for (auto& t : threads) t.join();
  control.set_stop_hook({});

  const std::uint64_t c_end = CycleClock::now();
  for (Task& t : tasks_) charge(t, c_end);  // a node that never finished: its last phase

  // What is still queued (sets that never matched, or what an abort or a stall left) is
  // dropped and counted, and so is the part of a set that was staged but never completed.
  for (Edge& e : edges_) {
    e.in->dropped += e.q.size();
    if (e.q.max_size() > e.in->max_depth) e.in->max_depth = e.q.max_size();
    e.in->depth = 0;
  }
  for (Task& t : tasks_) {
    for (std::size_t k = 0; k < t.staged.size(); ++k) {
      if (!t.staged[k]) continue;
      t.staged[k] = Packet{};
      ++t.n->stats.inputs[k].dropped;
    }
  }
  RunResult r;
  r.wall_ns = now_ns() - t_start;
  return r;
}

}  // namespace

std::unique_ptr<Executor> make_pool() { return std::make_unique<Pool>(); }

}  // namespace kestrel::detail
