// A small, fixed pseudo-random generator: the same numbers on every platform and library,
// unlike the C++ distributions, so seeded data sets and trained models are reproducible.
#pragma once

#include <cmath>
#include <cstdint>
#include <numbers>

namespace kestrel::vision {

/// splitmix64 (Steele, Lea, Flood 2014).
class SplitMix64 {
 public:
  explicit SplitMix64(std::uint64_t seed) : state_(seed) {}
  std::uint64_t next() {
    std::uint64_t z = (state_ += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
  }
  /// Uniform in [0, n), n > 0.
  std::uint64_t below(std::uint64_t n) { return next() % n; }
  /// Uniform in [0, 1).
  double uniform() { return double(next() >> 11) * 0x1.0p-53; }
  /// Uniform in [lo, hi).
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  /// Standard normal (Box-Muller).
  double normal() {
    double u1 = 1.0 - uniform(), u2 = uniform();
    return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * std::numbers::pi * u2);
  }

 private:
  std::uint64_t state_;
};

/// The seed of an independent stream per (seed, index, purpose): frame n of a seeded source
/// is the same whatever was rendered before it.
inline std::uint64_t stream_seed(std::uint64_t seed, std::uint64_t index, std::uint64_t purpose) {
  SplitMix64 r(seed * 0x9e3779b97f4a7c15ull ^ (index + 1) * 0xd1b54a32d192ed03ull ^
               purpose * 0xabc98388fb8fac03ull);
  r.next();
  return r.next();
}

}  // namespace kestrel::vision
