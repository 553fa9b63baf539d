// The executors' clock for wall time per call. On x86 with an invariant TSC a cycle-counter
// read costs ~12 ns here against ~30 ns for steady_clock (clock_gettime through the vDSO),
// and the sequential executor reads it once per hop; elsewhere it is steady_clock.
#pragma once

#include <cstdint>

#include "kestrel/clock.hpp"

#if defined(__x86_64__)
#include <x86intrin.h>
#endif

namespace kestrel::detail {

class CycleClock {
 public:
  /// Measures the tick rate once per process (2 ms); call before the first now().
  static void calibrate();
  /// Raw ticks; differences convert to nanoseconds with to_ns().
  static std::uint64_t now() {
#if defined(__x86_64__)
    if (use_tsc_) return __rdtsc();
#endif
    return static_cast<std::uint64_t>(now_ns());
  }
  static std::uint64_t to_ns(std::uint64_t ticks) {
    // Fixed point, 32 fractional bits: one multiply on the hot path.
    __extension__ using u128 = unsigned __int128;
    return static_cast<std::uint64_t>((static_cast<u128>(ticks) * ns_per_tick_q32_) >> 32);
  }

 private:
  static inline bool use_tsc_ = false;
  static inline std::uint64_t ns_per_tick_q32_ = std::uint64_t(1) << 32;
};

}  // namespace kestrel::detail
