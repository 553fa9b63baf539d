// Global operator new/delete replacement and a counting cv::MatAllocator.
//
// Each block carries a 16-byte header {tag, offset, size} just before the pointer handed
// out, so a free debits the node that allocated the block whoever frees it. Counters are
// per tag, one cache line each; OpenCV's Mat data bypasses operator new (cv::fastMalloc),
// hence the allocator, which tags UMatData the same way.
#include "memory.hpp"

#define KESTREL_MEM_API __attribute__((visibility("default")))

#include <cstdlib>
#include <cstring>
#include <new>
#include <opencv2/core/mat.hpp>

namespace kestrel::detail::mem {

__attribute__((tls_model("initial-exec"))) thread_local std::uint32_t t_tag = 0;

namespace {

struct alignas(64) Counters {
  std::atomic<std::uint64_t> alloc_bytes{0}, alloc_count{0};
  std::atomic<std::int64_t> live{0}, peak{0};
};

Counters g_counters[kMaxTags];
std::atomic<std::uint32_t> g_next_tag{1};
std::atomic<bool> g_active{false};

struct Header {
  std::uint32_t tag;
  std::uint32_t offset;  // from the start of the malloc'd block to the user pointer
  std::uint64_t size;
};
static_assert(sizeof(Header) == 16);

inline void debit(std::uint32_t tag, std::uint64_t size) {
  Counters& c = g_counters[tag];
  c.alloc_bytes.fetch_add(size, std::memory_order_relaxed);
  c.alloc_count.fetch_add(1, std::memory_order_relaxed);
  std::int64_t live = c.live.fetch_add(static_cast<std::int64_t>(size), std::memory_order_relaxed) +
                      static_cast<std::int64_t>(size);
  std::int64_t peak = c.peak.load(std::memory_order_relaxed);
  while (live > peak && !c.peak.compare_exchange_weak(peak, live, std::memory_order_relaxed)) {
  }
}

inline void credit(std::uint32_t tag, std::uint64_t size) {
  g_counters[tag].live.fetch_sub(static_cast<std::int64_t>(size), std::memory_order_relaxed);
}

#ifndef KESTREL_NO_ALLOC_HOOKS
void* allocate(std::size_t size, std::size_t align) {
  if (!g_active.load(std::memory_order_relaxed)) g_active.store(true, std::memory_order_relaxed);
  std::size_t offset = align > sizeof(Header) ? align : sizeof(Header);
  void* base;
  if (align > alignof(std::max_align_t)) {
    std::size_t total = (size + offset + align - 1) / align * align;
    base = std::aligned_alloc(align, total);
  } else {
    base = std::malloc(size + offset);
  }
  if (!base) return nullptr;
  char* user = static_cast<char*>(base) + offset;
  std::uint32_t tag = t_tag;
  auto* h = reinterpret_cast<Header*>(user - sizeof(Header));
  h->tag = tag;
  h->offset = static_cast<std::uint32_t>(offset);
  h->size = size;
  debit(tag, size);
  return user;
}

void release(void* p) noexcept {
  if (!p) return;
  auto* h = reinterpret_cast<Header*>(static_cast<char*>(p) - sizeof(Header));
  credit(h->tag, h->size);
  std::free(static_cast<char*>(p) - h->offset);
}

void* allocate_or_throw(std::size_t size, std::size_t align) {
  for (;;) {
    if (void* p = allocate(size, align)) return p;
    std::new_handler handler = std::get_new_handler();
    if (!handler) throw std::bad_alloc();
    handler();
  }
}

#endif  // KESTREL_NO_ALLOC_HOOKS

class CountingMatAllocator final : public cv::MatAllocator {
 public:
  cv::UMatData* allocate(int dims, const int* sizes, int type, void* data, size_t* step,
                         cv::AccessFlag flags, cv::UMatUsageFlags usage) const override {
    cv::UMatData* u = std_->allocate(dims, sizes, type, data, step, flags, usage);
    if (u) {
      u->currAllocator = this;
      if (!data) {  // memory the Mat owns: debit it
        std::uint32_t tag = t_tag;
        u->userdata = reinterpret_cast<void*>(static_cast<std::uintptr_t>(tag) + 1);
        debit(tag, u->size);
      }
    }
    return u;
  }
  bool allocate(cv::UMatData* u, cv::AccessFlag flags, cv::UMatUsageFlags usage) const override {
    return std_->allocate(u, flags, usage);
  }
  void deallocate(cv::UMatData* u) const override {
    if (!u) return;
    if (u->userdata) {
      credit(static_cast<std::uint32_t>(reinterpret_cast<std::uintptr_t>(u->userdata) - 1),
             u->size);
      u->userdata = nullptr;
    }
    u->currAllocator = std_;
    std_->deallocate(u);
  }

 private:
  const cv::MatAllocator* std_ = cv::Mat::getStdAllocator();
};

}  // namespace

std::uint32_t new_tag() {
  std::uint32_t t = g_next_tag.fetch_add(1, std::memory_order_relaxed);
  return t < kMaxTags ? t : 0;
}

TagTotals read(std::uint32_t tag) {
  const Counters& c = g_counters[tag];
  return {c.alloc_bytes.load(std::memory_order_relaxed),
          c.alloc_count.load(std::memory_order_relaxed), c.live.load(std::memory_order_relaxed),
          c.peak.load(std::memory_order_relaxed)};
}

bool active() { return g_active.load(std::memory_order_relaxed); }

void install_mat_allocator() {
  static CountingMatAllocator* allocator = [] {
    auto* a = new CountingMatAllocator();  // lives as long as any Mat might
    cv::Mat::setDefaultAllocator(a);
    return a;
  }();
  (void)allocator;
}

}  // namespace kestrel::detail::mem

#ifndef KESTREL_NO_ALLOC_HOOKS
using kestrel::detail::mem::allocate_or_throw;
using kestrel::detail::mem::release;

// The replaceable global allocation functions ([new.delete]), all of them, so that every
// pair matches.
KESTREL_MEM_API void* operator new(std::size_t n) { return allocate_or_throw(n, 0); }
KESTREL_MEM_API void* operator new[](std::size_t n) { return allocate_or_throw(n, 0); }
KESTREL_MEM_API void* operator new(std::size_t n, const std::nothrow_t&) noexcept {
  return kestrel::detail::mem::allocate(n, 0);
}
KESTREL_MEM_API void* operator new[](std::size_t n, const std::nothrow_t&) noexcept {
  return kestrel::detail::mem::allocate(n, 0);
}
KESTREL_MEM_API void* operator new(std::size_t n, std::align_val_t a) {
  return allocate_or_throw(n, static_cast<std::size_t>(a));
}
KESTREL_MEM_API void* operator new[](std::size_t n, std::align_val_t a) {
  return allocate_or_throw(n, static_cast<std::size_t>(a));
}
KESTREL_MEM_API void* operator new(std::size_t n, std::align_val_t a,
                                   const std::nothrow_t&) noexcept {
  return kestrel::detail::mem::allocate(n, static_cast<std::size_t>(a));
}
KESTREL_MEM_API void* operator new[](std::size_t n, std::align_val_t a,
                                     const std::nothrow_t&) noexcept {
  return kestrel::detail::mem::allocate(n, static_cast<std::size_t>(a));
}
KESTREL_MEM_API void operator delete(void* p) noexcept { release(p); }
KESTREL_MEM_API void operator delete[](void* p) noexcept { release(p); }
KESTREL_MEM_API void operator delete(void* p, std::size_t) noexcept { release(p); }
KESTREL_MEM_API void operator delete[](void* p, std::size_t) noexcept { release(p); }
KESTREL_MEM_API void operator delete(void* p, const std::nothrow_t&) noexcept { release(p); }
KESTREL_MEM_API void operator delete[](void* p, const std::nothrow_t&) noexcept { release(p); }
KESTREL_MEM_API void operator delete(void* p, std::align_val_t) noexcept { release(p); }
KESTREL_MEM_API void operator delete[](void* p, std::align_val_t) noexcept { release(p); }
KESTREL_MEM_API void operator delete(void* p, std::size_t, std::align_val_t) noexcept {
  release(p);
}
KESTREL_MEM_API void operator delete[](void* p, std::size_t, std::align_val_t) noexcept {
  release(p);
}
KESTREL_MEM_API void operator delete(void* p, std::align_val_t, const std::nothrow_t&) noexcept {
  release(p);
}
KESTREL_MEM_API void operator delete[](void* p, std::align_val_t, const std::nothrow_t&) noexcept {
  release(p);
}
#endif  // KESTREL_NO_ALLOC_HOOKS
