// How fast events come: the mean gap between them, for the DDS nodes' choices between
// sending (or waking) at once and letting several share one message (or one wake).
#pragma once

#include <algorithm>
#include <chrono>
#include <cstddef>
#include <limits>

namespace kestrel::dds {

/// The mean gap between events, an average of the last eight or so. A gap longer than
/// `longest` counts as `longest`, and so does the first event's, which has none before it:
/// a pause does not keep the mean high for long after the stream starts again, and a stream
/// of one event in `longest` or slower looks as slow as it is. Not thread-safe: the caller
/// keeps it under its own lock or on one thread.
class MeanGap {
 public:
  using Clock = std::chrono::steady_clock;

  explicit MeanGap(Clock::duration longest) : longest_(longest), mean_(longest) {}

  /// An event at `now`. Times that come out of order (two producers' clocks read before their
  /// lock) count as a gap of 0.
  void add(Clock::time_point now) {
    const Clock::duration gap =
        last_ == Clock::time_point{}
            ? longest_
            : std::clamp<Clock::duration>(now - last_, Clock::duration::zero(), longest_);
    mean_ += (gap - mean_) / 8;
    last_ = std::max(last_, now);
  }
  /// How many events the mean gap expects within `d`.
  std::size_t expected_within(Clock::duration d) const {
    return mean_.count() > 0 ? static_cast<std::size_t>(d / mean_)
                             : std::numeric_limits<std::size_t>::max();
  }
  /// The last event's time; the epoch before the first.
  Clock::time_point last() const { return last_; }

 private:
  const Clock::duration longest_;
  Clock::duration mean_;
  Clock::time_point last_{};
};

}  // namespace kestrel::dds
