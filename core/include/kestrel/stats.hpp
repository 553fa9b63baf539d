// What the executors and the monitor measure: per node, per input, per process, over time.
#pragma once

#include <array>
#include <atomic>
#include <bit>
#include <cstdint>
#include <map>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "kestrel/api.hpp"

namespace kestrel {

/// A log-linear histogram of non-negative integers (nanoseconds): 8 sub-buckets per power
/// of two, so a percentile is within 12.5% of the truth. Recording is a few instructions.
/// One thread records; any thread may read or copy it meanwhile.
class KESTREL_API Histogram {
 public:
  static constexpr int kSub = 8;
  static constexpr int kBuckets = (64 - 2) * kSub;  // index() of 2^64 - 1 is the last

  Histogram() = default;
  Histogram(const Histogram& o) { *this = o; }
  Histogram& operator=(const Histogram& o);

  void record(std::uint64_t v) {
    bump(counts_[index(v)], 1);
    bump(sum_, v);
    if (v > max_.load(std::memory_order_relaxed)) max_.store(v, std::memory_order_relaxed);
  }
  /// The samples recorded since `earlier` (a copy of this histogram taken before).
  Histogram since(const Histogram& earlier) const;
  /// The number of samples: a sum over the buckets, so that record() keeps one counter less.
  std::uint64_t count() const;
  /// The sum of the samples.
  std::uint64_t sum() const { return sum_.load(std::memory_order_relaxed); }
  std::uint64_t max() const { return max_.load(std::memory_order_relaxed); }
  double mean() const {
    std::uint64_t n = count();
    return n ? double(sum()) / double(n) : 0.0;
  }
  /// The value below which `q` (0..1) of the samples lie; 0 when empty.
  double quantile(double q) const;

 private:
  static void bump(std::atomic<std::uint64_t>& a, std::uint64_t d) {
    a.store(a.load(std::memory_order_relaxed) + d, std::memory_order_relaxed);  // one writer
  }
  static int index(std::uint64_t v) {
    if (v < kSub) return int(v);
    int msb = 63 - std::countl_zero(v);
    int sub = int((v >> (msb - 3)) & (kSub - 1));
    return (msb - 2) * kSub + sub;
  }
  static double lower_bound(int i);

  std::atomic<std::uint64_t> sum_{0}, max_{0};
  std::array<std::atomic<std::uint64_t>, kBuckets> counts_{};
};

/// What an executor counted for one input port.
struct InputStats {
  std::string port;
  std::uint64_t received = 0;   ///< packets taken from the port's queue
  std::uint64_t dropped = 0;    ///< overwritten by the `latest` policy or left unmatched
  std::uint64_t max_depth = 0;  ///< most packets queued at once
};

/// What one node's start() or stop() cost, on the thread that called it (Pipeline::run's).
struct LifecycleStats {
  double wall_s = 0;
  /// That thread's CPU time in the call, and what OpenCV's parallel_for_ workers spent for it.
  double cpu_s = 0;
  std::uint64_t alloc_bytes = 0, alloc_count = 0;  ///< allocated by the node in the call
};

/// Totals for one node over a run.
struct NodeStats {
  std::string id, type;
  std::uint64_t calls = 0;        ///< process calls
  std::uint64_t packets_in = 0;   ///< packets taken from all inputs
  std::uint64_t packets_out = 0;  ///< packets emitted
  std::uint64_t errors = 0;       ///< process calls that threw
  std::vector<InputStats> inputs;
  Histogram wall_ns;           ///< wall time per process call
  Histogram latency_ns;        ///< capture time to the end of the node's process call
  double run_s = 0;            ///< wall time inside process
  /// Time waiting for input (a paced source: for its tick). Pipelined: the node's thread
  /// waiting; pool: no call running or ready. Sequential: 0.
  double wait_s = 0;
  /// Time waiting for room downstream: with a set or a tick, held back by a full `block`
  /// queue. Pipelined and pool; sequential: 0.
  double blocked_s = 0;
  double queued_s = 0;         ///< pool: time ready and waiting for a worker; others: 0
  /// Sampled thread CPU time of process calls attributed to the node, with what OpenCV's
  /// parallel_for_ workers spent in its calls (Kestrel runs OpenCV's regions on its own).
  double cpu_s = 0;
  double cpu_share = 0;        ///< cpu_s over the wall time of the run phase (1.0 = one core)
  LifecycleStats start, stop;  ///< start() and stop(), outside cpu_s and run_s
  /// Allocated by the node from its construction to the end of its stop(), whoever freed it.
  std::uint64_t alloc_bytes = 0, alloc_count = 0;
  std::int64_t live_bytes = 0, peak_live_bytes = 0;
  double allocs_per_packet = 0;  ///< allocations per process call in the second half of the run
  std::map<std::string, nlohmann::json> metrics;  ///< published by the node (Context::metric)
  std::uint64_t dropped() const {
    std::uint64_t d = 0;
    for (const auto& in : inputs) d += in.dropped;
    return d;
  }
};

/// Wall and process CPU time of one phase of a run.
struct PhaseTimes {
  double wall_s = 0;
  double cpu_s = 0;  ///< the whole process's CPU time (user + system) in the phase
};

/// Whole-process figures over a run.
struct ProcessStats {
  /// From the process's start (exec) to the end of the run (the last stop() returned), as
  /// /usr/bin/time would count it; an embedder that runs several graphs gets its process's.
  double wall_s = 0;
  double cpu_s = 0;               ///< process CPU time (user + system) over wall_s
  double cpu_share = 0;           ///< cpu_s / wall_s (1.0 = one core)
  PhaseTimes start;               ///< every node's start()
  PhaseTimes run;                 ///< the executor: the first tick to the last process call
  PhaseTimes stop;                ///< every node's stop()
  std::vector<double> core_busy;  ///< each core's busy fraction, whole system (/proc/stat)
  std::uint64_t rss_bytes = 0, peak_rss_bytes = 0;
  double target_fps = 0;    ///< executor max_fps (0: unpaced)
  double achieved_fps = 0;  ///< source ticks per second in the run phase, the busiest source
};

/// A live param change (Pipeline::set_param, `kestrel run --control`) as it was applied to
/// its node, between two of its calls.
struct ParamChange {
  double t_s = 0;  ///< since the first start(), when it was applied
  std::string node, param;
  nlohmann::json from, to;
  std::uint64_t seq = 0;  ///< the first input set (or tick) processed with the new value
  std::string error;      ///< empty when applied; else why configure refused it (reverted)
};

/// One sample of the time series, taken every stats interval from the first start() and
/// once more after the last stop().
struct Sample {
  double t_s = 0;                 ///< since the first start()
  std::string phase;              ///< "start", "run" or "stop": the phase the sample ends in
  double cpu_share = 0;           ///< process, in the interval
  std::vector<double> core_busy;  ///< per core, in the interval
  std::uint64_t rss_bytes = 0;
  double fps = 0;  ///< source ticks per second in the interval
  struct Node {
    double cpu_share = 0;     ///< in the interval, start() and stop() included
    std::uint64_t calls = 0;  ///< in the interval
    std::int64_t live_bytes = 0;
    double latency_p50_ns = 0, latency_p99_ns = 0;  ///< in the interval
    std::vector<std::uint64_t> queue_depth;         ///< per input, now
    std::map<std::string, nlohmann::json> metrics;  ///< Context::metric values, now
    std::map<std::string, nlohmann::json> params;   ///< live params' values, now
  };
  std::vector<Node> nodes;  ///< in graph-file order
};

}  // namespace kestrel
