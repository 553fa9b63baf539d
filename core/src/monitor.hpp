// The monitor thread: at every stats interval it samples each worker thread's CPU clock, the
// process and per-core CPU, RSS and the nodes' live counters into the time series, and logs
// one summary line. No CPU clock is read around node calls (~300 ns-2 us each here).
#pragma once

#include <condition_variable>
#include <mutex>
#include <thread>
#include <vector>

#include "kestrel/stats.hpp"
#include "runtime.hpp"

namespace kestrel::detail {

std::uint64_t process_rss_bytes();
std::int64_t process_cpu_ns();

class Monitor {
 public:
  /// `interval_s` <= 0: no periodic samples, totals only.
  Monitor(RtGraph& g, double interval_s, std::vector<std::size_t> sources);
  ~Monitor();
  void start();
  /// Stops the thread and takes the last sample; call after the executor returned.
  void finish();

  std::vector<Sample> series;
  std::vector<double> node_cpu_ns;           // run totals
  std::vector<double> node_allocs_per_call;  // second half of the run
  ProcessStats process;

 private:
  struct Snapshot {
    std::int64_t t_ns = 0, process_cpu_ns = 0;
    std::vector<std::uint64_t> core_busy, core_total;
    std::vector<std::int64_t> thread_cpu;
    std::vector<std::uint64_t> run_ns, calls, alloc_count;
    std::vector<Histogram> latency;
  };
  Snapshot take();
  void sample(bool log = true);

  RtGraph& g_;
  double interval_s_;
  std::vector<std::size_t> sources_;
  Snapshot first_, last_;
  std::vector<Snapshot> history_;  // calls and allocations per sample, for steady state
  std::thread thread_;
  std::mutex mu_;
  std::condition_variable cv_;
  bool stop_ = false;
};

}  // namespace kestrel::detail
