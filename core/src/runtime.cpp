#include "runtime.hpp"

#include <pthread.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <thread>

#if defined(__linux__)
#include <sched.h>
#endif

#include "executor.hpp"
#include "kestrel/clock.hpp"
#include "kestrel/error.hpp"
#include "kestrel/params.hpp"
#include "memory.hpp"

namespace kestrel::detail {

void RunControl::request_stop() {
  {
    std::lock_guard lock(mu_);
    stop_.store(true, std::memory_order_release);
    if (stop_hook_) stop_hook_();
  }
  cv_.notify_all();
}

void RunControl::request_abort() {
  {
    std::lock_guard lock(mu_);
    abort_.store(true, std::memory_order_seq_cst);
    stop_.store(true, std::memory_order_release);
    if (abort_hook_) abort_hook_();
    if (stop_hook_) stop_hook_();
  }
  cv_.notify_all();
}

void RunControl::set_abort_hook(std::function<void()> hook) {
  std::lock_guard lock(mu_);
  abort_hook_ = std::move(hook);
}

void RunControl::set_stop_hook(std::function<void()> hook) {
  std::lock_guard lock(mu_);
  stop_hook_ = std::move(hook);
}

double source_fps(const RtGraph& g, const RtNode& n) {
  const double own = n.max_fps.load(std::memory_order_relaxed);
  return own > 0 ? own : g.executor.max_fps;
}

void apply_live(const RtGraph& g, RtNode& n, const Context& ctx) {
  LiveParams& l = *n.live;
  const std::shared_ptr<NodeLog>& log = ContextAccess::log(ctx);
  for (;;) {
    std::unique_lock lock(l.mu);
    if (l.queued.empty()) {
      n.live_pending.store(false, std::memory_order_release);
      return;
    }
    std::vector<LiveParams::Queued> changes = std::move(l.queued);
    l.queued.clear();
    const nlohmann::json next = l.accepted, prev = l.applied;
    lock.unlock();
    // The node is configured again with every param, the changed ones new: what configure
    // refuses (it passed a trial configure when it was accepted) is reverted and reported.
    // max_fps is the executor's pacing, not the node's: it applies whatever configure says.
    std::string error;
    if (std::any_of(changes.begin(), changes.end(),
                    [](const LiveParams::Queued& c) { return c.param != "max_fps"; })) {
      mem::TagScope tag(n.mem_tag);
      try {
        n.node->configure(Params(n.id, next, log));
      } catch (const std::exception& e) {
        error = e.what();
        try {
          n.node->configure(Params(n.id, prev, log));
        } catch (const std::exception& again) {
          error += "; configuring it back failed too: " + std::string(again.what());
        }
      }
    }
    const double t_s = double(now_ns() - g.t0_ns) / 1e9;
    const std::uint64_t seq = ctx.header().seq;
    auto text = [](const nlohmann::json& v) {
      return v.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
    };
    std::vector<std::string> lines;  // logged once the lock is released
    lock.lock();
    if (error.empty()) {
      l.applied = next;
    } else {
      // What was accepted on top of the refused change was checked against it: it goes too,
      // and is reported, not lost without a word.
      l.accepted = l.applied;
      for (auto& c : l.queued) {
        if (c.param == "max_fps") {
          changes.push_back(std::move(c));
          continue;
        }
        lines.push_back("live param '" + c.param + "' " + text(c.from) + " -> " + text(c.to) +
                        " dropped: accepted after a change that configure refused");
        l.done.push_back(ParamChange{t_s, n.id, std::move(c.param), std::move(c.from),
                                     std::move(c.to), seq,
                                     "dropped: accepted after a change that configure refused"});
      }
      l.queued.clear();
    }
    for (auto& c : changes) {
      const bool fps = c.param == "max_fps";
      if (fps) n.max_fps.store(c.to.get<double>(), std::memory_order_relaxed);
      const std::string why = fps ? std::string() : error;
      std::string line = "live param '" + c.param + "' " + text(c.from) + " -> " + text(c.to) +
                         " from seq " + std::to_string(seq);
      lines.push_back(why.empty() ? line : line + " refused by configure, reverted: " + why);
      l.done.push_back(ParamChange{t_s, n.id, std::move(c.param), std::move(c.from),
                                   std::move(c.to), seq, why});
    }
    lock.unlock();
    for (const auto& line : lines) {
      if (line.find(" refused by configure") != std::string::npos ||
          line.find(" dropped: ") != std::string::npos) {
        log->error(line);
      } else {
        log->info(line);
      }
    }
  }
}

std::size_t usable_cores() {
#if defined(__linux__)
  cpu_set_t cpus;
  CPU_ZERO(&cpus);
  if (sched_getaffinity(0, sizeof cpus, &cpus) == 0) {
    int n = CPU_COUNT(&cpus);
    if (n > 0) return static_cast<std::size_t>(n);
  }
#endif
  return std::max(1u, std::thread::hardware_concurrency());
}

std::unique_ptr<Executor> make_executor(const std::string& kind) {
  if (kind == "sequential") return make_sequential();
  if (kind == "pipelined") return make_pipelined();
  if (kind == "pool") return make_pool();
  throw Error(ErrorCode::kUsage, "unknown executor '" + kind + "' (sequential, pipelined or pool)");
}

std::string stall_message(const RtGraph& g, const char* executor,
                          const std::vector<std::pair<std::size_t, std::size_t>>& full) {
  std::string what;
  for (auto [i, queued] : full) {
    const RtEdge& e = g.edges[i];
    const RtNode& to = g.nodes[e.to];
    what += (what.empty() ? "'" : ", '") + to.id + "." +
            ContextAccess::input_name(*to.ctx, e.to_port) + "' (" + std::to_string(queued) +
            " queued)";
  }
  return std::string(executor) +
         " executor: every source is held back by a full block queue that no node can take "
         "from: " +
         what +
         "; each consumer waits for a matching packet on another input that cannot come (a "
         "larger queue or policy latest on that input lets the run go on)";
}

bool RunControl::sleep_until(std::int64_t deadline_ns) {
  std::unique_lock lock(mu_);
  auto tp = std::chrono::steady_clock::time_point(std::chrono::nanoseconds(deadline_ns));
  return !cv_.wait_until(lock, tp, [&] { return stop_.load(std::memory_order_acquire); });
}

void RunControl::fail(const std::string& message) {
  {
    std::lock_guard lock(mu_);
    if (error_.empty()) error_ = message;
  }
  request_stop();
}

std::string RunControl::error() const {
  std::lock_guard lock(mu_);
  return error_;
}

SourceClock::SourceClock(double max_fps, const RunOptions& options, std::int64_t start_ns)
    : period_ns(max_fps > 0 ? static_cast<std::int64_t>(1e9 / max_fps) : 0),
      next_due_ns(start_ns),
      end_ns(options.duration_s ? start_ns + static_cast<std::int64_t>(*options.duration_s * 1e9)
                                : 0),
      max_ticks(options.frames.value_or(0)),
      fps(max_fps) {}

std::int64_t SourceClock::take_due(std::int64_t now) {
  std::int64_t due = next_due_ns;
  // A tick that comes more than one period late restarts the schedule rather than bursting
  // to catch up: a late frame is not worth two.
  if (now - due > period_ns) due = now;
  next_due_ns = due + period_ns;
  return due;
}

namespace {
std::int64_t read_cpu(clockid_t c) {
  timespec ts{};
  if (clock_gettime(c, &ts) != 0) return -1;
  return std::int64_t(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}
}  // namespace

void ThreadSlot::enter() {
  std::lock_guard lock(mu);
  pthread_getcpuclockid(pthread_self(), &clock);
  start_cpu_ns = last_cpu_ns = read_cpu(clock);
  alive = true;
}

void ThreadSlot::leave() {
  std::lock_guard lock(mu);
  last_cpu_ns = read_cpu(clock);
  alive = false;
}

std::int64_t ThreadSlot::cpu_ns() {
  std::lock_guard lock(mu);
  if (alive) {
    std::int64_t now = read_cpu(clock);
    if (now >= 0) last_cpu_ns = now;
  }
  return last_cpu_ns - start_cpu_ns;
}

void cache_single_input(RtNode& n) {
  n.single.reset();
  if (n.match_inputs.size() != 1 || !n.latest_inputs.empty()) return;
  std::size_t port = n.match_inputs.front();
  n.single = RtNode::SingleInput{static_cast<std::size_t>(n.input_edge[port]), port,
                                 &n.stats.inputs[port]};
}

void process_failed(RtNode& n, Context& ctx, RunControl& control, const std::exception& e) {
  // Two calls of a reentrant node may fail at once under the pool: a locked increment.
  n.stats.errors.v.fetch_add(1, std::memory_order_relaxed);
  ContextAccess::emitted(ctx).clear();
  std::string msg = "node '" + n.id + "' (type '" + n.type + "') failed in process at seq " +
                    std::to_string(ctx.header().seq) + ": " + e.what();
  if (n.on_error == OnError::kSkip) {
    if (n.stats.errors <= 3) spdlog::warn("{} (on_error: skip, input set dropped)", msg);
  } else {
    control.fail(msg);
  }
}

void call_taps(RtNode& n, std::size_t port, const Packet& packet, RunControl& control) {
  for (auto& tap : n.taps[port]) {
    try {
      tap(packet);
    } catch (const std::exception& e) {
      control.fail("a tap on node '" + n.id + "' threw: " + e.what());
    }
  }
}

void ThreadSlot::run_ns(std::uint64_t now_cycles, std::vector<std::uint64_t>& out) const {
  out.clear();
  if (!node_run_ns) {
    out.resize(nodes.size(), 0);
    return;
  }
  for (std::size_t i : nodes) {
    // The total first, then the call under way (see account_call): a call whose time is in
    // the total reads as over.
    std::uint64_t run = node_run_ns[i].v.load(std::memory_order_acquire);
    if (call_node.load(std::memory_order_acquire) == i) {
      const std::uint64_t t0 = call_t0.load(std::memory_order_relaxed);
      if (now_cycles > t0) run += CycleClock::to_ns(now_cycles - t0);
    }
    out.push_back(run);
  }
}

void split_thread_cpu(double cpu, const std::vector<std::size_t>& nodes,
                      const std::vector<double>& run, std::vector<double>& out) {
  double total = 0;
  for (double r : run) total += r;
  for (std::size_t j = 0; j < nodes.size(); ++j) {
    out[nodes[j]] += nodes.size() == 1 ? cpu : total > 0 ? cpu * run[j] / total : 0.0;
  }
}

void process_helper_cpu(RtGraph& g, std::vector<std::int64_t>& helper,
                        std::vector<std::int64_t>& lifecycle) {
  helper.clear();
  for (const auto& n : g.nodes) helper.push_back(std::int64_t(mem::read(n.mem_tag).helper_cpu_ns));
  std::vector<std::int64_t> lifecycle_helper;
  g.lifecycle.cpu_ns(g.nodes, lifecycle, lifecycle_helper);
  for (std::size_t i = 0; i < helper.size(); ++i)
    helper[i] = std::max<std::int64_t>(helper[i] - lifecycle_helper[i], 0);
}

void LifecycleThread::begin(std::size_t index, std::uint32_t mem_tag) {
  std::lock_guard lock(mu_);
  pthread_getcpuclockid(pthread_self(), &clock_);
  cpu0_ = read_cpu(clock_);
  tag_ = mem_tag;
  helper0_ = mem::read(mem_tag).helper_cpu_ns;
  node_ = static_cast<long>(index);
}

void LifecycleThread::end(LivePhase& phase, std::int64_t wall_ns, std::uint64_t alloc_bytes,
                          std::uint64_t alloc_count) {
  std::lock_guard lock(mu_);
  const std::uint64_t helper = mem::read(tag_).helper_cpu_ns - helper0_;
  phase.cpu_ns += static_cast<std::uint64_t>(std::max<std::int64_t>(read_cpu(clock_) - cpu0_, 0));
  phase.cpu_ns += helper;
  phase.helper_cpu_ns += helper;
  phase.wall_ns += static_cast<std::uint64_t>(wall_ns);
  phase.alloc_bytes += alloc_bytes;
  phase.alloc_count += alloc_count;
  node_ = -1;
}

void LifecycleThread::cpu_ns(const std::deque<RtNode>& nodes, std::vector<std::int64_t>& out,
                             std::vector<std::int64_t>& helper) {
  std::lock_guard lock(mu_);
  out.clear();
  helper.clear();
  for (const auto& n : nodes) {
    out.push_back(std::int64_t(std::uint64_t(n.start_phase.cpu_ns) + n.stop_phase.cpu_ns));
    helper.push_back(
        std::int64_t(std::uint64_t(n.start_phase.helper_cpu_ns) + n.stop_phase.helper_cpu_ns));
  }
  if (node_ >= 0) {
    const auto i = static_cast<std::size_t>(node_);
    std::int64_t now = read_cpu(clock_);
    if (now > cpu0_) out[i] += now - cpu0_;
    const auto h = std::int64_t(mem::read(tag_).helper_cpu_ns - helper0_);
    out[i] += h;
    helper[i] += h;
  }
}

namespace {

// Measures one start() or stop() call, whether it returns or throws.
class PhaseCall {
 public:
  PhaseCall(RtGraph& g, std::size_t index, LivePhase& phase)
      : g_(g), tag_(g.nodes[index].mem_tag), phase_(phase), before_(mem::read(tag_)) {
    phase_.begin_ns = t0_ = now_ns();
    g_.lifecycle.begin(index, tag_);
  }
  ~PhaseCall() {
    mem::TagTotals after = mem::read(tag_);
    g_.lifecycle.end(phase_, now_ns() - t0_, after.alloc_bytes - before_.alloc_bytes,
                     after.alloc_count - before_.alloc_count);
  }
  PhaseCall(const PhaseCall&) = delete;
  PhaseCall& operator=(const PhaseCall&) = delete;

 private:
  RtGraph& g_;
  std::uint32_t tag_;
  LivePhase& phase_;
  mem::TagTotals before_;
  std::int64_t t0_ = 0;
};

}  // namespace

bool start_nodes(RtGraph& g, RunControl& control) {
  for (std::size_t i : g.order) {
    RtNode& n = g.nodes[i];
    {
      mem::TagScope tag(n.mem_tag);
      PhaseCall measured(g, i, n.start_phase);
      try {
        NodeAccess::bind(*n.node, *n.ctx);
        n.node->start();
        n.started = true;
      } catch (const std::exception& e) {
        control.fail("node '" + n.id + "' (type '" + n.type + "') failed to start: " + e.what());
      }
    }
    if (!n.started) {  // once its start() is measured: the stops are measured on their own
      stop_nodes(g, control);
      return false;
    }
  }
  return true;
}

void stop_nodes(RtGraph& g, RunControl& control) {
  for (std::size_t i : g.order) {
    RtNode& n = g.nodes[i];
    if (!n.started) continue;
    n.started = false;
    mem::TagScope tag(n.mem_tag);
    // A writer reads this to discard rather than commit (Context::run_failed).
    ContextAccess::set_run_failed(*n.ctx, !control.error().empty());
    PhaseCall measured(g, i, n.stop_phase);
    try {
      n.node->stop();
    } catch (const std::exception& e) {
      control.fail("node '" + n.id + "' (type '" + n.type + "') failed to stop: " + e.what());
    }
  }
}

}  // namespace kestrel::detail
