// The hand-off from Cyclone DDS's threads to a node's: the newest samples a reader's listener
// has converted, waiting for the node's next tick.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <utility>
#include <vector>

namespace kestrel::dds {

/// The newest `capacity` values that producers (Cyclone DDS's receive thread, or a writer's
/// thread for a reader in the same process) have filled, for one consumer (the node's thread)
/// to take oldest first. A value is filled in place, outside the lock, so a large image's copy
/// holds up nobody, and is taken by swapping it with the consumer's: buffers go round between
/// the slots and the consumer (a cv::Mat keeps its block when create() asks the same size),
/// so in steady state nothing is allocated. When `capacity` values wait, the oldest is dropped
/// for a new one and counted: the node keeps the newest, as a keep-last reader would.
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
  explicit Inbox(std::size_t capacity)
      : capacity_(capacity < 1 ? 1 : capacity), ready_(capacity_, nullptr) {}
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
  /// Queues a filled slot from begin() and wakes the consumer. With `capacity` values waiting
  /// already, the oldest is dropped (its slot goes back to the free ones) and counted.
  void commit(T* slot) {
    {
      std::lock_guard lock(mutex_);
      if (count_ >= capacity_) {
        free_.push_back(pop_oldest());
        ++dropped_;
      }
      ready_[(head_ + count_) % capacity_] = slot;
      ++count_;
    }
    wake_.notify_one();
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
  /// Waits until a value waits, poke() was called since the last wait, or `deadline`
  /// passes; true unless the deadline passed with neither.
  bool wait_until(std::chrono::steady_clock::time_point deadline) {
    std::unique_lock lock(mutex_);
    const bool woken =
        wake_.wait_until(lock, deadline, [this] { return count_ > 0 || poked_; });
    poked_ = false;
    return woken;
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

  const std::size_t capacity_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::vector<std::unique_ptr<T>> owned_;  // every slot ever made
  std::vector<T*> free_;
  std::vector<T*> ready_;  // a ring: count_ values from head_, oldest first
  std::size_t head_ = 0, count_ = 0;
  std::uint64_t dropped_ = 0;
  bool poked_ = false;
};

}  // namespace kestrel::dds
