#include "kestrel/stats.hpp"

#include <algorithm>

namespace kestrel {

Histogram& Histogram::operator=(const Histogram& o) {
  if (this == &o) return *this;
  for (int i = 0; i < kBuckets; ++i)
    counts_[i].store(o.counts_[i].load(std::memory_order_relaxed), std::memory_order_relaxed);
  sum_.store(o.sum_.load(std::memory_order_relaxed), std::memory_order_relaxed);
  max_.store(o.max_.load(std::memory_order_relaxed), std::memory_order_relaxed);
  return *this;
}

Histogram Histogram::since(const Histogram& earlier) const {
  Histogram d;
  std::uint64_t top = 0;
  for (int i = 0; i < kBuckets; ++i) {
    std::uint64_t n = counts_[i].load(std::memory_order_relaxed) -
                      earlier.counts_[i].load(std::memory_order_relaxed);
    d.counts_[i].store(n, std::memory_order_relaxed);
    if (n) top = i;
  }
  d.sum_.store(sum_.load(std::memory_order_relaxed) - earlier.sum_.load(std::memory_order_relaxed),
               std::memory_order_relaxed);
  // The interval's maximum is not kept; the top bucket's upper edge bounds it.
  std::uint64_t bound = top + 1 < kBuckets ? std::uint64_t(lower_bound(int(top) + 1)) : max();
  d.max_.store(d.count() ? std::min(bound, max()) : 0, std::memory_order_relaxed);
  return d;
}

std::uint64_t Histogram::count() const {
  std::uint64_t n = 0;
  for (const auto& c : counts_) n += c.load(std::memory_order_relaxed);
  return n;
}

double Histogram::lower_bound(int i) {
  if (i < kSub) return i;
  int msb = i / kSub + 2;
  int sub = i % kSub;
  return double((std::uint64_t(1) << msb) + (std::uint64_t(sub) << (msb - 3)));
}

double Histogram::quantile(double q) const {
  std::uint64_t total = count();
  if (total == 0) return 0.0;
  auto rank = static_cast<std::uint64_t>(q * double(total - 1));
  std::uint64_t seen = 0;
  for (int i = 0; i < kBuckets; ++i) {
    std::uint64_t n = counts_[i].load(std::memory_order_relaxed);
    if (n == 0) continue;
    if (seen + n > rank) {
      // Interpolate inside the bucket; never report beyond the true maximum.
      double lo = lower_bound(i), hi = (i + 1 < kBuckets) ? lower_bound(i + 1) : lo;
      double frac = (double(rank - seen) + 0.5) / double(n);
      return std::min(lo + (hi - lo) * frac, double(max()));
    }
    seen += n;
  }
  return double(max());
}

}  // namespace kestrel
