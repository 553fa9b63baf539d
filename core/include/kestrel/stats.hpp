// Counters and histograms the executors keep for every node.
#pragma once

#include <array>
#include <bit>
#include <cstdint>
#include <string>
#include <vector>

#include "kestrel/api.hpp"

namespace kestrel {

/// A log-linear histogram of non-negative integers (nanoseconds): 8 sub-buckets per power
/// of two, so a percentile is within 12.5% of the truth. Recording is a few instructions.
class KESTREL_API Histogram {
 public:
  static constexpr int kSub = 8;
  static constexpr int kBuckets = 64 * kSub;

  void record(std::uint64_t v) {
    ++counts_[index(v)];
    ++count_;
    sum_ += v;
    if (v > max_) max_ = v;
  }
  void merge(const Histogram& o);
  std::uint64_t count() const { return count_; }
  std::uint64_t max() const { return max_; }
  double mean() const { return count_ ? double(sum_) / double(count_) : 0.0; }
  /// The value below which `q` (0..1) of the samples lie; 0 when empty.
  double quantile(double q) const;

 private:
  static int index(std::uint64_t v) {
    if (v < kSub) return int(v);
    int msb = 63 - std::countl_zero(v);
    int sub = int((v >> (msb - 3)) & (kSub - 1));
    return (msb - 2) * kSub + sub;
  }
  static double lower_bound(int i);

  std::array<std::uint64_t, kBuckets> counts_{};
  std::uint64_t count_ = 0, sum_ = 0, max_ = 0;
};

/// What an executor counted for one input port.
struct InputStats {
  std::string port;
  std::uint64_t received = 0;  ///< packets that reached the port's queue
  std::uint64_t dropped = 0;   ///< overwritten by the `latest` policy or left unmatched
  std::uint64_t max_depth = 0; ///< most packets queued at once
};

/// What an executor counted for one node.
struct NodeStats {
  std::string id, type;
  std::uint64_t calls = 0;        ///< process calls
  std::uint64_t packets_out = 0;  ///< packets emitted
  std::uint64_t errors = 0;       ///< process calls that threw
  std::vector<InputStats> inputs;
  Histogram wall_ns;  ///< wall time per process call
};

}  // namespace kestrel
