// How many calls of a node are inside process() at once: the pool executor's tests read it
// from the node's metrics (published in stop()) to see whether its calls overlapped.
#pragma once

#include <atomic>
#include <kestrel/plugin.hpp>

namespace kestrel_test {

class OverlapMeter {
 public:
  /// Counts one call in for as long as it lives.
  class Inside {
   public:
    explicit Inside(OverlapMeter& m) : m_(m) {
      int now = m_.inside_.fetch_add(1) + 1;
      int most = m_.most_.load();
      while (now > most && !m_.most_.compare_exchange_weak(most, now)) {
      }
      m_.calls_.fetch_add(1);
    }
    ~Inside() { m_.inside_.fetch_sub(1); }
    Inside(const Inside&) = delete;
    Inside& operator=(const Inside&) = delete;

   private:
    OverlapMeter& m_;
  };

  /// Calls inside now.
  int inside() const { return inside_.load(); }

  /// `max_concurrent` (most calls inside at once) and `calls`.
  void publish(kestrel::Context& ctx) const {
    ctx.metric("max_concurrent", most_.load());
    ctx.metric("calls", calls_.load());
  }

 private:
  std::atomic<int> inside_{0}, most_{0};
  std::atomic<std::uint64_t> calls_{0};
};

}  // namespace kestrel_test
