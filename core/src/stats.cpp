#include "kestrel/stats.hpp"

#include <algorithm>

namespace kestrel {

void Histogram::merge(const Histogram& o) {
  for (int i = 0; i < kBuckets; ++i) counts_[i] += o.counts_[i];
  count_ += o.count_;
  sum_ += o.sum_;
  max_ = std::max(max_, o.max_);
}

double Histogram::lower_bound(int i) {
  if (i < kSub) return i;
  int msb = i / kSub + 2;
  int sub = i % kSub;
  return double((std::uint64_t(1) << msb) + (std::uint64_t(sub) << (msb - 3)));
}

double Histogram::quantile(double q) const {
  if (count_ == 0) return 0.0;
  auto rank = static_cast<std::uint64_t>(q * double(count_ - 1));
  std::uint64_t seen = 0;
  for (int i = 0; i < kBuckets; ++i) {
    if (counts_[i] == 0) continue;
    if (seen + counts_[i] > rank) {
      // Interpolate inside the bucket; never report beyond the true maximum.
      double lo = lower_bound(i), hi = (i + 1 < kBuckets) ? lower_bound(i + 1) : lo;
      double frac = (double(rank - seen) + 0.5) / double(counts_[i]);
      return std::min(lo + (hi - lo) * frac, double(max_));
    }
    seen += counts_[i];
  }
  return double(max_);
}

}  // namespace kestrel
