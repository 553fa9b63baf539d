// The hand-off from Cyclone DDS's threads to a node's: the newest samples a reader's listener
// has converted, waiting for the node's next tick.
#pragma once

#include <algorithm>
#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <utility>
#include <vector>

#include "kestrel/dds/mean_gap.hpp"

namespace kestrel::dds {

/// The newest `capacity` values that producers (Cyclone DDS's receive thread, or a writer's
/// thread for a reader in the same process) have filled, for one consumer (the node's thread)
/// to take oldest first. A value is filled in place, outside the lock, so a large image's copy
/// holds up nobody, and is taken by swapping it with the consumer's: buffers go round between
/// the slots and the consumer (a cv::Mat keeps its block when create() asks the same size),
/// so in steady state nothing is allocated. When `capacity` values wait, the oldest is dropped
/// for a new one and counted: the node keeps the newest, as a keep-last reader would.
///
/// A waiting consumer is woken for each value while values come seldom. While two or more
/// come within `hold` (a constructor argument; the mean gap of the last few says), a wake is
/// shared, as a network card moderates its interrupts: the consumer sleeps until `batch`
/// values wait, or until `hold` has passed with one at least, so none waits more than `hold`
/// longer than it would have. Short of `batch` its own timer wakes it, not a producer: a
/// producer's wake is a system call (and an interrupt to a sleeping core) on the thread that
/// delivers the values, once a batch. On a small board a wake and a sleep cost more than the
/// copy of a small sample.
///
/// Every change of state is made under one mutex, which orders a producer's writes to a slot
/// before the consumer's reads of it, and the consumer's before the next producer's (what
/// TSan checks in dds_inbox_test).
/// @code
/// T* slot = inbox.begin();  // producer
/// fill(*slot);
/// inbox.commit(slot);
/// ...
/// if (inbox.take(mine)) use(mine);  // consumer: mine now holds the oldest value
/// @endcode
template <class T>
class Inbox {
 public:
  using Clock = std::chrono::steady_clock;

  /// Keeps the newest `capacity` values. `batch` of 2 or more with a `hold` above zero lets
  /// a wake be shared by up to `batch` values (at most a quarter of the capacity, so that
  /// producers still have three quarters of it while the consumer wakes and drains) that
  /// come less than `hold` apart; otherwise every value wakes a waiting consumer.
  explicit Inbox(std::size_t capacity, std::size_t batch = 0,
                 std::chrono::nanoseconds hold = std::chrono::nanoseconds(0))
      : capacity_(capacity < 1 ? 1 : capacity),
        batch_(hold.count() > 0 ? std::min(batch, capacity_ / 4) : 0),
        hold_(hold),
        ready_(capacity_, nullptr),
        gap_(std::max<Clock::duration>(kLongGap, hold)) {}
  Inbox(const Inbox&) = delete;
  Inbox& operator=(const Inbox&) = delete;

  /// A slot for a producer to fill; commit() it once filled. A free slot if
  /// one is left, else a new one: nothing waiting is dropped before a newer value is ready to
  /// take its place. At most capacity + one slot per producer filling at once are made.
  T* begin() {
    std::lock_guard lock(mutex_);
    if (!free_.empty()) {
      T* s = free_.back();
      free_.pop_back();
      return s;
    }
    owned_.push_back(std::make_unique<T>());
    return owned_.back().get();
  }
  /// Queues a filled slot from begin() and wakes a sleeping consumer once as many values wait
  /// as it sleeps for (one, or a shared wake's count). With `capacity` values waiting
  /// already, the oldest is dropped (its slot goes back to the free ones) and counted.
  void commit(T* slot) {
    const Clock::time_point now = batch_ > 1 ? Clock::now() : Clock::time_point{};
    bool wake = false;
    {
      std::lock_guard lock(mutex_);
      if (batch_ > 1) gap_.add(now);
      if (count_ >= capacity_) {
        free_.push_back(pop_oldest());
        ++dropped_;
      }
      ready_[(head_ + count_) % capacity_] = slot;
      ++count_;
      wake = wanted_ > 0 && count_ >= wanted_;
      if (wake) wanted_ = 0;  // one wake is enough
    }
    if (wake) wake_.notify_one();
  }
  /// Swaps the oldest waiting value into `out` (and `out`'s old content into the slot, for a
  /// producer to reuse); false when none waits.
  bool take(T& out) {
    std::lock_guard lock(mutex_);
    if (count_ == 0) return false;
    T* s = pop_oldest();
    using std::swap;
    swap(out, *s);
    free_.push_back(s);
    return true;
  }
  /// Wakes the consumer without a value: something it polls has changed (a publisher came or
  /// went).
  void poke() {
    {
      std::lock_guard lock(mutex_);
      poked_ = true;
    }
    wake_.notify_one();
  }
  /// Waits until a value waits (while values come fast, until `batch` wait, or the hold has
  /// passed with one at least), poke() was called since the last wait, or `deadline` passes;
  /// true unless the deadline passed with neither.
  bool wait_until(Clock::time_point deadline) {
    std::unique_lock lock(mutex_);
    if (count_ > 0 || poked_) {
      poked_ = false;
      return true;
    }
    ++sleeps_;
    std::size_t want = 1;
    Clock::time_point hold_end = deadline;
    if (batch_ > 1) {
      const Clock::time_point now = Clock::now();
      const std::size_t expected = gap_.expected_within(hold_);
      if (expected >= 2 && now - gap_.last() < hold_) {
        want = batch_;
        hold_end = std::min(deadline, now + hold_);
      }
    }
    wanted_ = want;
    bool woken = wake_.wait_until(lock, hold_end, [&] { return count_ >= want || poked_; });
    if (!woken && count_ == 0 && hold_end < deadline) {
      // The hold passed with nothing: the values stopped; the next one wakes at once.
      ++sleeps_;
      wanted_ = 1;
      woken = wake_.wait_until(lock, deadline, [this] { return count_ > 0 || poked_; });
    }
    woken = count_ > 0 || poked_;
    wanted_ = 0;
    poked_ = false;
    return woken;
  }
  /// The times a wait found nothing to return and slept (a wait whose hold passed with
  /// nothing sleeps twice): each costs the consumer's thread a sleep and a wake.
  std::uint64_t sleeps() const {
    std::lock_guard lock(mutex_);
    return sleeps_;
  }
  /// Values dropped for newer ones since the inbox was made.
  std::uint64_t dropped() const {
    std::lock_guard lock(mutex_);
    return dropped_;
  }
  /// Values waiting now.
  std::size_t waiting() const {
    std::lock_guard lock(mutex_);
    return count_;
  }

 private:
  T* pop_oldest() {  // with the lock held and count_ > 0
    T* s = ready_[head_];
    head_ = (head_ + 1) % capacity_;
    --count_;
    return s;
  }

  // The longest gap the mean counts (or the hold, if that is longer): a stream of one value
  // a hold or slower is never held.
  static constexpr Clock::duration kLongGap = std::chrono::milliseconds(10);

  const std::size_t capacity_;
  const std::size_t batch_;  // 0: every value wakes
  const Clock::duration hold_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::vector<std::unique_ptr<T>> owned_;  // every slot ever made
  std::vector<T*> free_;
  std::vector<T*> ready_;  // a ring: count_ values from head_, oldest first
  std::size_t head_ = 0, count_ = 0;
  std::uint64_t dropped_ = 0, sleeps_ = 0;
  bool poked_ = false;
  std::size_t wanted_ = 0;  // a sleeping consumer wakes once this many wait; 0: none sleeps
  MeanGap gap_;             // between the values committed
};

}  // namespace kestrel::dds
