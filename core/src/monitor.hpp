// The monitor thread: at every stats interval it samples each worker thread's CPU clock, the
// process and per-core CPU, RSS and the nodes' live counters and metrics into the time series,
// and logs one summary line. No CPU clock is read around process calls (~300 ns-2 us each
// here); start() and stop() are measured around each call (runtime.cpp).
#pragma once

#include <atomic>
#include <condition_variable>
#include <mutex>
#include <thread>
#include <vector>

#include "kestrel/stats.hpp"
#include "runtime.hpp"

namespace kestrel::detail {

std::uint64_t process_rss_bytes();
/// CPU time of the process since it started, every thread it had included.
std::int64_t process_cpu_ns();
/// The process's start (its exec, from /proc/self/stat) on the steady clock.
std::int64_t process_start_ns();

/// Samples from the first start() to the last stop(): start() and stop() show in the series.
class Monitor {
 public:
  /// `interval_s` <= 0: no periodic samples, totals only.
  Monitor(RtGraph& g, double interval_s, std::vector<std::size_t> sources);
  ~Monitor();
  /// Before the first start().
  void start();
  /// Around the executor: the run phase, between the start() and stop() phases.
  void begin_run();
  void end_run();
  /// Stops the thread and takes the last sample; call after the last stop().
  void finish();
  /// Steady-clock time of start(): the series' and the trace's zero.
  std::int64_t t0_ns() const { return first_.t_ns; }

  std::vector<Sample> series;
  std::vector<double> node_cpu_ns;           // run totals
  std::vector<double> node_allocs_per_call;  // second half of the run
  ProcessStats process;

 private:
  struct Snapshot {
    std::int64_t t_ns = 0, process_cpu_ns = 0;
    std::vector<std::uint64_t> core_busy, core_total;
    std::vector<std::int64_t> thread_cpu;
    std::vector<std::vector<std::uint64_t>> thread_run_ns;  // per thread, per node it may run
    std::vector<std::uint64_t> run_ns, calls, alloc_count;
    std::vector<std::int64_t> lifecycle_cpu;  // per node, start() + stop() so far
    // Per node, CPU that OpenCV's workers spent in its process calls so far (cv_parallel.cpp).
    std::vector<std::int64_t> helper_cpu;
    std::vector<Histogram> latency;
  };
  enum Phase { kStart, kRun, kStop };
  Snapshot take();
  void sample(bool log = true);

  RtGraph& g_;
  double interval_s_;
  std::vector<std::size_t> sources_;
  std::atomic<int> phase_{kStart};
  Snapshot first_, last_;
  Snapshot run_begin_, run_end_;  // light (no histograms); set once each, read in finish
  bool ran_ = false;
  std::vector<Snapshot> history_;  // calls and allocations per sample, for steady state
  std::thread thread_;
  std::mutex mu_;
  std::condition_variable cv_;
  bool stop_ = false;
};

}  // namespace kestrel::detail
