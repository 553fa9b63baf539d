// The queue of an edge in an executor whose queues one thread, or one lock, guards: the
// sequential and pool executors.
#pragma once

#include <cstddef>
#include <vector>

#include "kestrel/graph.hpp"
#include "kestrel/packet.hpp"

namespace kestrel::detail {

// What a push did besides queueing the packet.
enum class Pushed { kQueued, kDropped, kFull };

// A growable ring of packets; one per edge. A `latest` queue at capacity drops its oldest
// packet; a `block` queue that reaches its capacity reports it, and the executor then holds
// back whatever would push into it (see Queues). A queue whose consumer has finished
// discards what it is given. The common push is one compare.
class LocalQueue {
 public:
  LocalQueue(std::size_t capacity, Policy policy)
      : cap_(capacity), latest_(policy == Policy::kLatest), ring_(4), mask_(3) {}
  Pushed push(Packet&& p) {
    if (size_ + 1 >= cap_) [[unlikely]]
      return push_at_capacity(std::move(p));
    append(std::move(p));
    return Pushed::kQueued;
  }
  // The slot is left empty by the move: nothing to reset.
  bool pop(Packet& out) {
    if (size_ == 0) return false;
    out = std::move(ring_[head_]);
    head_ = (head_ + 1) & mask_;
    --size_;
    return true;
  }
  std::size_t size() const { return size_; }
  std::size_t max_size() const { return max_size_; }
  // A `block` queue at (or, after a call that emitted more than there was room for, over)
  // its capacity.
  bool full() const { return !latest_ && !gone_ && size_ >= cap_; }
  // The consumer will never pop again: returns how many packets were queued, now discarded,
  // and every later push is discarded too.
  std::size_t consumer_gone() {
    std::size_t n = size_;
    while (size_ > 0) pop_front();
    gone_ = true;
    cap_ = 0;  // every push takes the slow path, which discards
    return n;
  }

 private:
  Pushed push_at_capacity(Packet&& p) {
    if (gone_) return Pushed::kDropped;  // the caller's packet goes with the emitted list
    if (!latest_) {
      append(std::move(p));
      return Pushed::kFull;
    }
    Pushed r = Pushed::kQueued;
    if (size_ >= cap_) {
      pop_front();
      r = Pushed::kDropped;
    }
    append(std::move(p));
    return r;
  }
  void append(Packet&& p) {
    if (size_ > mask_) grow();
    ring_[(head_ + size_) & mask_] = std::move(p);
    if (++size_ > max_size_) max_size_ = size_;
  }
  void pop_front() {
    ring_[head_] = Packet{};
    head_ = (head_ + 1) & mask_;
    --size_;
  }
  void grow() {
    std::vector<Packet> bigger(ring_.size() * 2);
    for (std::size_t i = 0; i < size_; ++i) bigger[i] = std::move(ring_[(head_ + i) & mask_]);
    ring_ = std::move(bigger);
    mask_ = ring_.size() - 1;
    head_ = 0;
  }
  std::size_t cap_;
  bool latest_, gone_ = false;
  std::vector<Packet> ring_;
  std::size_t mask_;
  std::size_t head_ = 0, size_ = 0, max_size_ = 0;
};

}  // namespace kestrel::detail
