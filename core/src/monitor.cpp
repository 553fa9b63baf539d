#include "monitor.hpp"

#include <spdlog/spdlog.h>
#include <time.h>
#include <unistd.h>

#include <fstream>
#include <sstream>

#include "memory.hpp"

namespace kestrel::detail {

namespace {

// Busy and total jiffies of each core, from /proc/stat.
void read_cores(std::vector<std::uint64_t>& busy, std::vector<std::uint64_t>& total) {
  busy.clear();
  total.clear();
  std::ifstream in("/proc/stat");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("cpu", 0) != 0 || line.size() < 4 ||
        !std::isdigit(static_cast<unsigned char>(line[3])))
      continue;
    std::istringstream ss(line.substr(line.find(' ')));
    std::uint64_t v, sum = 0, idle = 0;
    for (int field = 0; ss >> v; ++field) {
      if (field < 8) sum += v;  // user nice system idle iowait irq softirq steal
      if (field == 3 || field == 4) idle += v;
    }
    busy.push_back(sum - idle);
    total.push_back(sum);
  }
}

std::uint64_t read_status_kb(const char* key) {
  std::ifstream in("/proc/self/status");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind(key, 0) == 0) return std::stoull(line.substr(std::string(key).size())) * 1024;
  }
  return 0;
}

}  // namespace

std::uint64_t process_rss_bytes() {
  std::ifstream in("/proc/self/statm");
  std::uint64_t size = 0, resident = 0;
  in >> size >> resident;
  return resident * static_cast<std::uint64_t>(sysconf(_SC_PAGESIZE));
}

std::int64_t process_cpu_ns() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return std::int64_t(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

namespace {

std::int64_t clock_ns(clockid_t c) {
  timespec ts{};
  clock_gettime(c, &ts);
  return std::int64_t(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

// When libkestrel was loaded, the fallback where /proc cannot be read: a few milliseconds
// after the exec.
const std::int64_t g_loaded_ns = now_ns();

// The process's start in ticks since boot: field 22 of /proc/self/stat, counted after the
// command name, which may hold spaces and parentheses itself.
std::int64_t start_ticks() {
  std::ifstream in("/proc/self/stat");
  std::string stat((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  auto close = stat.rfind(')');
  if (close == std::string::npos) return -1;
  std::istringstream fields(stat.substr(close + 1));
  std::string f;
  for (int field = 3; fields >> f; ++field) {
    if (field == 22) return std::stoll(f);
  }
  return -1;
}

}  // namespace

std::int64_t process_start_ns() {
  static const std::int64_t start = [] {
    std::int64_t ticks = -1;
    try {
      ticks = start_ticks();
    } catch (const std::exception&) {  // a malformed number: use the fallback
    }
    long hz = sysconf(_SC_CLK_TCK);
    if (ticks < 0 || hz <= 0) return g_loaded_ns;
    // The kernel counts the start on the boot-time clock; carry it onto the steady clock.
    std::int64_t since_start = clock_ns(CLOCK_BOOTTIME) - ticks * (1'000'000'000 / hz);
    std::int64_t start_ns = now_ns() - since_start;
    return start_ns < g_loaded_ns ? start_ns : g_loaded_ns;
  }();
  return start;
}

namespace {

std::vector<double> shares(const std::vector<std::uint64_t>& b0,
                           const std::vector<std::uint64_t>& t0,
                           const std::vector<std::uint64_t>& b1,
                           const std::vector<std::uint64_t>& t1) {
  std::vector<double> out;
  for (std::size_t i = 0; i < b1.size() && i < b0.size(); ++i) {
    std::uint64_t dt = t1[i] - t0[i];
    out.push_back(dt ? double(b1[i] - b0[i]) / double(dt) : 0.0);
  }
  return out;
}

}  // namespace

Monitor::Monitor(RtGraph& g, double interval_s, std::vector<std::size_t> sources)
    : g_(g), interval_s_(interval_s), sources_(std::move(sources)) {
  node_cpu_ns.assign(g.nodes.size(), 0.0);
  node_allocs_per_call.assign(g.nodes.size(), 0.0);
}

Monitor::~Monitor() {
  if (thread_.joinable()) finish();
}

Monitor::Snapshot Monitor::take() {
  Snapshot s;
  s.t_ns = now_ns();
  s.process_cpu_ns = process_cpu_ns();
  read_cores(s.core_busy, s.core_total);
  const std::uint64_t cycles = CycleClock::now();
  for (auto& t : g_.threads) {
    s.thread_cpu.push_back(t.cpu_ns());
    t.run_ns(cycles, s.thread_run_ns.emplace_back());
  }
  for (auto& n : g_.nodes) {
    s.run_ns.push_back(n.stats.run_ns());
    s.calls.push_back(n.stats.calls);
    s.alloc_count.push_back(mem::read(n.mem_tag).alloc_count);
    s.latency.push_back(n.stats.latency_ns);
  }
  process_helper_cpu(g_, s.helper_cpu, s.lifecycle_cpu);
  return s;
}

void Monitor::start() {
  first_ = last_ = take();
  if (interval_s_ <= 0) return;
  thread_ = std::thread([this] {
    std::unique_lock lock(mu_);
    auto period = std::chrono::duration<double>(interval_s_);
    while (!cv_.wait_for(lock, period, [&] { return stop_; })) {
      lock.unlock();
      sample();
      lock.lock();
    }
  });
}

void Monitor::begin_run() {
  Snapshot s = take();
  s.latency.clear();
  std::lock_guard lock(mu_);
  run_begin_ = std::move(s);
  ran_ = true;
  phase_.store(kRun, std::memory_order_relaxed);
}

void Monitor::end_run() {
  Snapshot s = take();
  s.latency.clear();
  std::lock_guard lock(mu_);
  run_end_ = std::move(s);
  phase_.store(kStop, std::memory_order_relaxed);
}

void Monitor::sample(bool log) {
  Snapshot now = take();
  const Snapshot& was = last_;
  double dt_ns = double(now.t_ns - was.t_ns);
  if (dt_ns <= 0) return;
  Sample s;
  s.t_s = double(now.t_ns - first_.t_ns) / 1e9;
  static constexpr const char* kPhases[] = {"start", "run", "stop"};
  const int phase = phase_.load(std::memory_order_relaxed);
  s.phase = kPhases[phase];
  s.cpu_share = double(now.process_cpu_ns - was.process_cpu_ns) / dt_ns;
  s.core_busy = shares(was.core_busy, was.core_total, now.core_busy, now.core_total);
  s.rss_bytes = process_rss_bytes();
  s.nodes.resize(g_.nodes.size());
  // A thread's CPU time goes to its nodes in proportion to their wall time on that thread in
  // the interval: under the pool, a node that two workers ran gets a part of each.
  std::vector<double> cpu(g_.nodes.size(), 0.0), run;
  for (std::size_t k = 0; k < g_.threads.size(); ++k) {
    const auto& run_now = now.thread_run_ns[k];
    const auto& run_was = was.thread_run_ns[k];
    run.clear();
    // A sample counts a call under way up to its read; the call's end can make the next
    // difference short by the clock reads' skew, never below 0.
    for (std::size_t j = 0; j < run_now.size(); ++j)
      run.push_back(std::max(double(std::int64_t(run_now[j] - run_was[j])), 0.0));
    split_thread_cpu(double(now.thread_cpu[k] - was.thread_cpu[k]), g_.threads[k].nodes, run, cpu);
  }
  for (std::size_t i = 0; i < g_.nodes.size(); ++i) {
    node_cpu_ns[i] += cpu[i];
    s.nodes[i].cpu_share += cpu[i] / dt_ns;
  }
  for (std::size_t i = 0; i < g_.nodes.size(); ++i) {
    auto& n = g_.nodes[i];
    auto& ns = s.nodes[i];
    // start() and stop() run on the caller's thread, measured apart (not in node_cpu_ns).
    ns.cpu_share += double(now.lifecycle_cpu[i] - was.lifecycle_cpu[i]) / dt_ns;
    // What OpenCV's workers ran for its process calls is the node's too.
    const double helper = double(std::max<std::int64_t>(now.helper_cpu[i] - was.helper_cpu[i], 0));
    node_cpu_ns[i] += helper;
    ns.cpu_share += helper / dt_ns;
    ns.calls = now.calls[i] - was.calls[i];
    ns.live_bytes = mem::read(n.mem_tag).live_bytes;
    ns.metrics = ContextAccess::metrics(*n.ctx);
    if (!n.live->live.empty() || n.source) {
      std::lock_guard lock(n.live->mu);
      for (const auto& name : n.live->live) ns.params[name] = n.live->applied[name];
      if (n.source) ns.params["max_fps"] = source_fps(g_, n);
    }
    Histogram lat = now.latency[i].since(was.latency[i]);
    ns.latency_p50_ns = lat.quantile(0.5);
    ns.latency_p99_ns = lat.quantile(0.99);
    for (auto& in : n.stats.inputs) ns.queue_depth.push_back(in.depth);
  }
  for (std::size_t src : sources_) {
    s.fps = std::max(s.fps, double(now.calls[src] - was.calls[src]) * 1e9 / dt_ns);
  }
  double cores = 0;
  for (double c : s.core_busy) cores += c;
  if (log)
    spdlog::info(
        "t={:.1f}s fps {:.1f}{} cpu {:.0f}% of a core (machine {:.0f}% of {} cores) rss {:.1f} MB",
        s.t_s, s.fps, g_.executor.max_fps > 0 ? fmt::format("/{:g}", g_.executor.max_fps) : "",
        s.cpu_share * 100, s.core_busy.empty() ? 0.0 : cores * 100 / double(s.core_busy.size()),
        s.core_busy.size(), double(s.rss_bytes) / 1e6);
  if (log && spdlog::should_log(spdlog::level::debug)) {
    for (std::size_t i = 0; i < g_.nodes.size(); ++i) {
      spdlog::debug(
          "  {:<16} calls {:>7} cpu {:5.1f}% live {:.1f} kB latency p50 {:.2f} ms p99 {:.2f} ms",
          g_.nodes[i].id, s.nodes[i].calls, s.nodes[i].cpu_share * 100,
          double(s.nodes[i].live_bytes) / 1e3, s.nodes[i].latency_p50_ns / 1e6,
          s.nodes[i].latency_p99_ns / 1e6);
    }
  }
  {
    std::lock_guard lock(mu_);
    series.push_back(std::move(s));
    if (phase == kRun) {  // the steady state is the run phase's
      Snapshot light = now;
      light.latency.clear();
      history_.push_back(std::move(light));
    }
    last_ = std::move(now);
  }
}

void Monitor::finish() {
  {
    std::lock_guard lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
  sample(false);  // the summary follows; no log line for the last partial interval
  const Snapshot& end = last_;
  if (!ran_) {  // a start() failed: no run phase, everything after it is the stop phase
    run_begin_ = run_end_ = end;
    run_begin_.latency.clear();
    run_end_.latency.clear();
  }
  auto phase = [](const Snapshot& a, const Snapshot& b) {
    return PhaseTimes{double(b.t_ns - a.t_ns) / 1e9,
                      double(b.process_cpu_ns - a.process_cpu_ns) / 1e9};
  };
  process.start = phase(first_, run_begin_);
  process.run = phase(run_begin_, run_end_);
  process.stop = phase(run_end_, end);
  process.wall_s = double(end.t_ns - process_start_ns()) / 1e9;
  process.cpu_s = double(end.process_cpu_ns) / 1e9;
  process.cpu_share = process.wall_s > 0 ? process.cpu_s / process.wall_s : 0;
  process.core_busy = shares(first_.core_busy, first_.core_total, end.core_busy, end.core_total);
  process.rss_bytes = process_rss_bytes();
  process.peak_rss_bytes = read_status_kb("VmHWM:");
  process.target_fps = g_.executor.max_fps;
  const double run_ns = double(run_end_.t_ns - run_begin_.t_ns);
  for (std::size_t src : sources_) {
    // The tick that said end of stream produced no frame.
    double frames =
        double(end.calls[src]) - (g_.nodes[src].ctx->end_of_stream_requested() ? 1.0 : 0.0);
    process.achieved_fps = std::max(process.achieved_fps, run_ns > 0 ? frames * 1e9 / run_ns : 0);
    if (g_.nodes[src].max_fps > 0) process.target_fps = g_.nodes[src].max_fps;
  }
  // Steady state: from the run-phase sample nearest the middle of the run to its end.
  std::vector<const Snapshot*> run{&run_begin_};
  for (const auto& h : history_) {
    if (h.t_ns < run_end_.t_ns) run.push_back(&h);
  }
  const Snapshot& mid = *run[run.size() / 2 < run.size() - 1 ? run.size() / 2 : 0];
  for (std::size_t i = 0; i < g_.nodes.size(); ++i) {
    std::uint64_t calls = run_end_.calls[i] - mid.calls[i];
    node_allocs_per_call[i] =
        calls ? double(run_end_.alloc_count[i] - mid.alloc_count[i]) / double(calls) : 0.0;
  }
}

}  // namespace kestrel::detail
