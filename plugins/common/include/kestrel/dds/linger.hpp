// A bounded wait before a batching writer sends what it holds: while writes come fast, a
// sample may wait up to a period for the next ones to share its datagram; a thread of the
// writer's own sends what is left once the writes stop.
#pragma once

#include <sys/timerfd.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <cstdint>
#include <functional>
#include <system_error>
#include <thread>
#include <utility>

#include "kestrel/dds/mean_gap.hpp"

namespace kestrel::dds {

/// Decides, write by write, whether a batching writer may hold its sample for others to join
/// it (hold()), and bounds the hold by `period` (the "linger" of a network sender).
/// - A sample is held only while the mean gap between the last writes (about eight) says two
///   or more come within the period; a slower stream flushes each write at once.
/// - While writes go on, the middleware sends a message as soon as the next sample does not
///   fit in it, and hold() tells the caller to flush once the oldest held sample is half a
///   period old (small samples fill a message slowly).
/// - Once they stop, a thread of the linger's own flushes. It sleeps in a kernel timer
///   (timerfd) set half a period ahead, which hold() pushes back at most every quarter
///   period, so while the stream runs the thread is never woken (a wake on a small board
///   costs more than the timer's system call), and it fires within half a period of the
///   last write, itself less than half a period after the oldest held sample.
/// So no sample is held longer than `period` (and the scheduling of the thread).
///
/// hold() is called from one thread (the node's); `flush` runs on the linger's thread, so it
/// must be safe beside the writer's own calls (a Cyclone DDS writer locks itself for both).
/// @code
/// Linger linger(std::chrono::microseconds(200), [w] { dds_write_flush(w); });
/// dds_write(w, &sample);
/// if (!linger.hold(Linger::Clock::now())) dds_write_flush(w);
/// @endcode
class Linger {
 public:
  using Clock = std::chrono::steady_clock;  // CLOCK_MONOTONIC, as the timer's

  /// Throws std::system_error when the kernel gives no timer.
  Linger(std::chrono::nanoseconds period, std::function<void()> flush)
      : period_(std::max<Clock::duration>(period, std::chrono::microseconds(1))),
        flush_(std::move(flush)),
        timer_(timerfd_create(CLOCK_MONOTONIC, TFD_CLOEXEC)) {
    if (timer_ < 0) throw std::system_error(errno, std::generic_category(), "timerfd_create");
    try {
      thread_ = std::thread([this] { run(); });
    } catch (...) {
      close(timer_);
      throw;
    }
  }
  Linger(const Linger&) = delete;
  Linger& operator=(const Linger&) = delete;
  /// Stops the thread; what is held is the caller's to flush.
  ~Linger() {
    stop_.store(true, std::memory_order_release);
    arm(std::chrono::nanoseconds(1));  // the thread wakes, sees stop_ and ends
    thread_.join();
    close(timer_);
  }

  /// Called after each write made at `now`: true when the sample may be held (it goes with
  /// a later write, or the thread flushes it within the period), false when the caller should
  /// flush now.
  bool hold(Clock::time_point now) {
    gap_.add(now);
    if (gap_.expected_within(period_) < 2 || (held_ && now - held_since_ >= period_ / 2)) {
      held_ = false;
      pending_.store(false, std::memory_order_release);  // the caller flushes: nothing is left
      return false;
    }
    if (!held_) {
      held_ = true;
      held_since_ = now;
    }
    // The timer fires half a period after its last push: never while writes come, and
    // within half a period of the last one. Pushed at most every quarter period.
    if (now - armed_at_ >= period_ / 4) {
      arm(period_ / 2);
      armed_at_ = now;
    }
    pending_.store(true, std::memory_order_release);
    return true;
  }
  /// The flushes the thread has made.
  std::uint64_t flushes() const { return flushes_.load(std::memory_order_relaxed); }

 private:
  void arm(Clock::duration after) {
    const auto ns = std::chrono::duration_cast<std::chrono::nanoseconds>(after).count();
    itimerspec spec{};
    spec.it_value.tv_sec = static_cast<time_t>(ns / 1'000'000'000);
    spec.it_value.tv_nsec = static_cast<long>(ns % 1'000'000'000);
    timerfd_settime(timer_, 0, &spec, nullptr);
  }
  void run() {
    for (;;) {
      std::uint64_t expirations = 0;
      const ssize_t got = read(timer_, &expirations, sizeof expirations);
      if (stop_.load(std::memory_order_acquire)) return;
      if (got != static_cast<ssize_t>(sizeof expirations)) {
        if (errno == EINTR) continue;
        return;  // not reached for a timerfd; without it, hold() still bounds the hold
      }
      if (pending_.exchange(false, std::memory_order_acq_rel)) {
        flush_();
        flushes_.fetch_add(1, std::memory_order_relaxed);
      }
    }
  }

  const Clock::duration period_;
  const std::function<void()> flush_;
  const int timer_;
  // hold()'s own, on the caller's thread: the gaps between writes (a gap of 10 ms, or of
  // the period if that is longer, counts as no longer), and the oldest hold's time.
  MeanGap gap_{std::max<Clock::duration>(std::chrono::milliseconds(10), period_)};
  Clock::time_point held_since_{}, armed_at_{};
  bool held_ = false;  // a sample is held since held_since_, as far as hold() knows
  // Shared with the thread: a sample is held and the thread has not flushed since.
  std::atomic<bool> pending_{false};
  std::atomic<bool> stop_{false};
  std::atomic<std::uint64_t> flushes_{0};
  std::thread thread_;
};

}  // namespace kestrel::dds
