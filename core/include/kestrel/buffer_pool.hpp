// Buffers that come back: the per-port pools behind Context::reuse and Context::emit.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <new>
#include <utility>

#include "kestrel/api.hpp"

namespace kestrel {

/// Makes a pooled payload safe to hand out again: called on every object a port's pool gives
/// out (Context::reuse, Context::emit), before the node fills it. The object is the previous
/// user's, stale but with its buffers; prepare() must drop every buffer that something else
/// may still share, so that filling the object cannot write into it. The primary does
/// nothing, right for types whose buffers nobody else can hold (std::vector, Eigen vectors,
/// numbers, strings).
///
/// A type holding a cv::Mat must specialise it: a downstream node may keep a shallow copy or
/// an ROI of the Mat after dropping the packet. kestrel::release_if_shared (kestrel/types.hpp)
/// does the Mat's part:
/// @code
/// struct Blobs { cv::Mat labels; std::vector<cv::Rect> boxes; };
/// KESTREL_TYPE(Blobs, "my_plugin.blobs");
/// template <>
/// struct kestrel::Recycle<Blobs> {
///   static void prepare(Blobs& b) { kestrel::release_if_shared(b.labels); }
/// };
/// @endcode
/// Specialise it next to the type's KESTREL_TYPE, so that every node sees it.
template <class T>
struct Recycle {
  static void prepare(T&) {}
};

namespace detail {

class PortPool;

/// What a port's pool keeps of one object: the object (in PooledObject<T>) and the storage of
/// the control block of the shared_ptr that hands it out, so handing it out again allocates
/// nothing.
struct PoolSlot {
  static constexpr std::size_t kBlockBytes = 48;  // libstdc++'s control block here is 32
  alignas(std::max_align_t) unsigned char block[kBlockBytes];
  PortPool* pool = nullptr;
  void (*destroy)(PoolSlot*) = nullptr;  // deletes the PooledObject<T>
};

template <class T>
struct PooledObject final : PoolSlot {
  T value{};
};

/// The free objects of one output port of one node, shared by the node's sibling contexts.
///
/// take() runs on the worker calling the node; give_back() runs on whichever thread drops
/// the last reference to a packet. Both lock one mutex: it orders the last reader's use of an
/// object before the next writer's (what TSan checks). The pool outlives its node while
/// objects it handed out are alive: once closed (the node's contexts are gone), an object
/// coming back is freed, and the last one frees the pool.
class KESTREL_API PortPool {
 public:
  /// Most free objects kept; one coming back beyond is freed.
  static constexpr std::uint32_t kMaxFree = 64;

  PortPool() = default;
  PortPool(const PortPool&) = delete;
  PortPool& operator=(const PortPool&) = delete;

  /// An object of this pool (T: the port's payload type, the same at every call), prepared by
  /// Recycle<T>; it returns here when the last shared_ptr to it (or to its packets) goes.
  template <class T>
  std::shared_ptr<T> take() {
    PooledObject<T>* o = static_cast<PooledObject<T>*>(pop());
    if (!o) {
      try {
        o = new PooledObject<T>();
      } catch (...) {
        cancel_take();
        throw;
      }
      o->pool = this;
      o->destroy = [](PoolSlot* s) { delete static_cast<PooledObject<T>*>(s); };
    }
    try {
      Recycle<T>::prepare(o->value);
      return std::shared_ptr<T>(&o->value, NoDelete{}, SlotAllocator<char>{o});
    } catch (...) {  // SlotAllocator's fallback ran out of memory, or prepare threw
      give_back(o);
      throw;
    }
  }

  /// The owner's (the node's contexts, through NodeShared) last word: frees the free objects
  /// and lets the last one out free the pool (`this` may be gone on return).
  void close() noexcept;

  /// Free objects now (tests).
  std::uint32_t free_count() const;

 private:
  // The object stays constructed in its slot when the last shared_ptr goes; it comes back
  // when the control block's storage does (SlotAllocator::deallocate), the last thing the
  // shared_ptr does with it, so that a weak_ptr still pinning the block keeps it out.
  struct NoDelete {
    void operator()(const void*) const noexcept {}
  };
  template <class U>
  struct SlotAllocator {
    using value_type = U;
    PoolSlot* slot;
    explicit SlotAllocator(PoolSlot* s) noexcept : slot(s) {}
    template <class V>
    SlotAllocator(const SlotAllocator<V>& o) noexcept : slot(o.slot) {}  // NOLINT: rebinding
    U* allocate(std::size_t n) {
      if (fits(n)) return reinterpret_cast<U*>(slot->block);
      return static_cast<U*>(::operator new(n * sizeof(U)));  // another library's larger block
    }
    void deallocate(U* p, std::size_t n) noexcept {
      if (!fits(n)) ::operator delete(p);
      slot->pool->give_back(slot);
    }
    static constexpr bool fits(std::size_t n) {
      return n == 1 && sizeof(U) <= PoolSlot::kBlockBytes && alignof(U) <= alignof(PoolSlot);
    }
    template <class V>
    bool operator==(const SlotAllocator<V>& o) const noexcept {
      return slot == o.slot;
    }
  };

  ~PortPool() = default;  // by close() or give_back() only
  PoolSlot* pop();        // counts the object out, free or not (null: make one)
  void cancel_take() noexcept;
  void give_back(PoolSlot* s) noexcept;

  mutable std::mutex mu_;
  PoolSlot* free_[kMaxFree];
  std::uint32_t free_count_ = 0;
  std::uint32_t out_ = 0;  // handed out and not back
  bool open_ = true;
};

}  // namespace detail
}  // namespace kestrel
