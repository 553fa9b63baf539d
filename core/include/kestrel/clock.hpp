// The clock every packet header and measurement uses.
#pragma once

#include <chrono>
#include <cstdint>

namespace kestrel {

/// Nanoseconds on the steady clock: capture times, latencies and wall times all use it.
inline std::int64_t now_ns() noexcept {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

}  // namespace kestrel
