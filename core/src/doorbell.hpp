// How an idle worker sleeps and is woken: a futex doorbell, shared by the pipelined and pool
// executors.
#pragma once

#include <atomic>
#include <cerrno>
#include <cstdint>
#include <thread>

#if defined(__linux__)
#include <linux/futex.h>
#include <sys/syscall.h>
#include <time.h>
#include <unistd.h>
#endif

#include "kestrel/clock.hpp"

#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define KESTREL_CPU_RELAX() _mm_pause()
#elif defined(__aarch64__)
#define KESTREL_CPU_RELAX() asm volatile("yield" ::: "memory")
#else
#define KESTREL_CPU_RELAX() std::this_thread::yield()
#endif

namespace kestrel::detail {

// Sleeping on a 32-bit word until it changes from `expected`, and waking its sleeper: a
// futex on Linux, so that a sleep can end at a steady-clock deadline (libstdc++'s atomic wait
// has none, and skips the wake-up call for waiters it did not count). False when the
// deadline passed.
inline bool futex_wait(std::atomic<std::uint32_t>& word, std::uint32_t expected,
                       std::int64_t deadline_ns) {
#if defined(__linux__)
  timespec ts{static_cast<time_t>(deadline_ns / 1'000'000'000),
              static_cast<long>(deadline_ns % 1'000'000'000)};
  long r = syscall(SYS_futex, reinterpret_cast<std::uint32_t*>(&word), FUTEX_WAIT_BITSET_PRIVATE,
                   expected, deadline_ns > 0 ? &ts : nullptr, nullptr, FUTEX_BITSET_MATCH_ANY);
  return !(r != 0 && errno == ETIMEDOUT);
#else
  (void)deadline_ns;  // no deadlines here: anticipation is off
  word.wait(expected, std::memory_order_seq_cst);
  return true;
#endif
}

inline void futex_wake(std::atomic<std::uint32_t>& word) {
#if defined(__linux__)
  syscall(SYS_futex, reinterpret_cast<std::uint32_t*>(&word), FUTEX_WAKE_PRIVATE, 1, nullptr,
          nullptr, 0);
#else
  word.notify_one();
#endif
}

// A worker's wake-up primitive. Anyone who may have made the worker's wait condition true
// rings it; ringing costs one load unless the worker sleeps. seq_cst on `sleeping_` and on
// the queue indices orders "publish, then check sleeping" against "announce sleep, then check
// the condition", so a wake-up is never lost.
class Doorbell {
 public:
  static constexpr int kMinYields = 64;
  void ring() {
    if (sleeping_.load(std::memory_order_seq_cst)) {
      epoch_.fetch_add(1, std::memory_order_seq_cst);
      futex_wake(epoch_);
    }
  }
  /// Spins for `spin_ns`, then sleeps until rung with `ready()` true, or until `deadline_ns`
  /// (steady clock; 0: none). False when the deadline came first.
  template <class Ready>
  bool wait_until(Ready ready, std::int64_t spin_ns, std::int64_t deadline_ns) {
    if (spin(ready, spin_ns)) return true;
    for (;;) {
      std::uint32_t e = epoch_.load(std::memory_order_seq_cst);
      sleeping_.store(true, std::memory_order_seq_cst);
      if (ready()) {
        sleeping_.store(false, std::memory_order_seq_cst);
        return true;
      }
      bool rung = futex_wait(epoch_, e, deadline_ns);
      sleeping_.store(false, std::memory_order_seq_cst);
      if (ready()) return true;
      if (!rung) return false;
    }
  }
  // Spins for `spin_ns`, then sleeps until rung. With `wake_at_ns` (steady clock, > 0) the
  // sleep ends there at the latest, and the worker spins up to `then_spin_ns` for what it
  // waits for before it sleeps again: a paced packet is met awake.
  template <class Ready>
  void wait(Ready ready, std::int64_t spin_ns, std::int64_t wake_at_ns = 0,
            std::int64_t then_spin_ns = 0) {
    if (wait_until(ready, spin_ns, wake_at_ns)) return;
    wait_until(ready, then_spin_ns, 0);  // no deadline: returns once ready
  }

 private:
  // A short pause-spin catches a handoff already under way; then yield, so that with more
  // workers than cores the thread about to produce gets this core, until the budget is
  // spent. The budget counts yields as well as time: with more workers than cores a yield
  // lasts as long as the others run, and a worker that slept after a few of them would need
  // a futex wake-up (microseconds) for its next packet.
  template <class Ready>
  static bool spin(Ready& ready, std::int64_t spin_ns) {
    if (spin_ns <= 0) return false;
    for (int i = 0; i < 64; ++i) {
      if (ready()) return true;
      KESTREL_CPU_RELAX();
    }
    std::int64_t until = now_ns() + spin_ns;
    for (int yields = 0;; ++yields) {
      if (ready()) return true;
      std::this_thread::yield();
      if (yields >= kMinYields && now_ns() >= until) return false;
    }
  }

  alignas(64) std::atomic<std::uint32_t> epoch_{0};
  std::atomic<bool> sleeping_{false};
};

}  // namespace kestrel::detail
