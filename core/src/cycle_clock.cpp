#include "cycle_clock.hpp"

#include <fstream>
#include <mutex>
#include <string>

namespace kestrel::detail {

namespace {

bool invariant_tsc() {
#if defined(__x86_64__)
  std::ifstream in("/proc/cpuinfo");
  std::string line;
  while (std::getline(in, line)) {
    if (line.rfind("flags", 0) == 0) {
      return line.find(" constant_tsc") != std::string::npos &&
             line.find(" nonstop_tsc") != std::string::npos;
    }
  }
#endif
  return false;
}

}  // namespace

void CycleClock::calibrate() {
  static std::once_flag once;
  std::call_once(once, [] {
#if defined(__x86_64__)
    if (!invariant_tsc()) return;
    // 2 ms against the steady clock: the ratio is then good to ~1e-5.
    std::int64_t t0 = now_ns();
    std::uint64_t c0 = __rdtsc();
    std::int64_t t1;
    do t1 = now_ns();
    while (t1 - t0 < 2'000'000);
    std::uint64_t c1 = __rdtsc();
    if (c1 <= c0) return;
    ns_per_tick_q32_ = static_cast<std::uint64_t>(double(t1 - t0) / double(c1 - c0) * 4294967296.0);
    use_tsc_ = true;
#endif
  });
}

}  // namespace kestrel::detail
