// The process's allocator: the malloc family and global operator new/delete, on top of glibc.
//
// libkestrel defines malloc, free, calloc, realloc, reallocarray, posix_memalign, aligned_alloc,
// memalign, valloc, pvalloc and malloc_usable_size, which glibc supports as a replacement allocator
// ("Replacing malloc" in its manual): it is a DT_NEEDED of every executable that runs nodes
// and comes before libc in the lookup order, so every allocation of the process from its start
// (libc's own, the loader's once relocated, OpenCV's cv::fastMalloc, Eigen's aligned ones)
// lands here, and operator new shares the same path. Each block is glibc's with a 16-byte
// header {tag, offset, size | magic} just before the pointer handed out, so a free credits the
// node that allocated the block whoever frees it. Counters are per tag, one cache line each.
//
// Nothing here allocates, locks or calls into the loader (the tag is initial-exec TLS), so
// the hooks cannot recurse; every counter is an atomic. A pointer without our magic (glibc's
// chunk size field, where our magic would be, is below 2^48) came from glibc directly and
// goes back to it uncounted: it cannot happen when the hooks are in from process start, but
// it costs one compare to make it harmless.
#include "memory.hpp"

#include <dlfcn.h>
#include <errno.h>
#include <malloc.h>
#include <unistd.h>

#include <bit>
#include <cstddef>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <new>

#include "kestrel/error.hpp"

#define KESTREL_MEM_API __attribute__((visibility("default")))

#ifndef KESTREL_NO_ALLOC_HOOKS
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void __libc_free(void*);
void* __libc_memalign(std::size_t, std::size_t);
}
#endif

namespace kestrel::detail::mem {

__attribute__((tls_model("initial-exec"))) thread_local std::uint32_t t_tag = 0;
__attribute__((tls_model("initial-exec"))) thread_local bool t_shared = false;

namespace {

// live_bytes and the slot's generation share one word, state = generation * 2^48 + live, so
// that a free checks the generation and credits in one compare-and-swap: a block of an earlier
// owner of the slot can never be credited to the new one, however the free races the reuse.
// |live| < 2^47 (the address space), so (state + 2^47) >> 48 is the generation. All zero is
// generation 0 with nothing live, so the table needs no initialisation (it is in .bss and
// usable before any constructor runs).
constexpr int kGenShift = 48;
constexpr std::uint64_t kLiveBias = std::uint64_t(1) << 47;
constexpr std::uint64_t kLiveMask = (std::uint64_t(1) << kGenShift) - 1;

struct alignas(64) Counters {
  std::atomic<std::uint64_t> alloc_bytes{0}, alloc_count{0};
  std::atomic<std::uint64_t> state{0};
  std::atomic<std::int64_t> peak{0};
  std::atomic<std::uint64_t> helper_cpu_ns{0};
};

Counters g_counters[kMaxTags];

inline std::uint32_t slot_of(std::uint32_t tag) { return tag & 0xffff; }
inline std::uint64_t gen_of_tag(std::uint32_t tag) { return tag >> 16; }
inline std::uint64_t gen_of_state(std::uint64_t s) { return (s + kLiveBias) >> kGenShift; }
inline std::int64_t live_of_state(std::uint64_t s) {
  return std::int64_t((s + kLiveBias) & kLiveMask) - std::int64_t(kLiveBias);
}

// Tag 0 (outside every node: the loader, the monitor, a library's own threads) is counted
// nowhere and read by no one, so its blocks cost only their header: every thread outside a
// node would otherwise share one contended cache line.
//
// A node's tag is its slot's current generation: no check needed. It is debited by one thread
// at a time (the executor never overlaps a node's calls, and threads a library starts have
// tag 0), so its totals and peak take a plain load and store, not a locked read-modify-write;
// live_bytes, credited from any thread, is the one atomic add. The exception is a node's
// parallel_for_ region, whose caller and workers debit it at once: they set t_shared.
inline void debit(std::uint32_t tag, std::uint64_t size) {
  const std::uint32_t slot = slot_of(tag);
  if (slot == 0) return;
  Counters& c = g_counters[slot];
  std::int64_t live = live_of_state(c.state.fetch_add(size, std::memory_order_relaxed) + size);
  if (t_shared) [[unlikely]] {  // other threads debit this tag now
    c.alloc_bytes.fetch_add(size, std::memory_order_relaxed);
    c.alloc_count.fetch_add(1, std::memory_order_relaxed);
    std::int64_t peak = c.peak.load(std::memory_order_relaxed);
    while (live > peak && !c.peak.compare_exchange_weak(peak, live, std::memory_order_relaxed)) {
    }
    return;
  }
  c.alloc_bytes.store(c.alloc_bytes.load(std::memory_order_relaxed) + size,
                      std::memory_order_relaxed);
  c.alloc_count.store(c.alloc_count.load(std::memory_order_relaxed) + 1, std::memory_order_relaxed);
  if (live > c.peak.load(std::memory_order_relaxed)) c.peak.store(live, std::memory_order_relaxed);
}

inline void credit(std::uint32_t tag, std::uint64_t size) {
  if (slot_of(tag) == 0) return;
  Counters& c = g_counters[slot_of(tag)];
  std::uint64_t s = c.state.load(std::memory_order_relaxed);
  do {
    if (gen_of_state(s) != gen_of_tag(tag)) return;  // the slot has another owner now
  } while (!c.state.compare_exchange_weak(s, s - size, std::memory_order_relaxed));
}

// Tag slots: a stack of released ones, then the never used. Only loading and destroying
// pipelines take the lock, never an allocation.
std::mutex g_tags_mu;
std::uint16_t g_released[kMaxTags];
std::uint32_t g_released_count = 0;
std::uint32_t g_next_fresh = 1;
std::uint16_t g_generation[kMaxTags];

std::atomic<bool> g_active{false};

#ifndef KESTREL_NO_ALLOC_HOOKS

struct Header {
  std::uint32_t tag;
  std::uint32_t offset;  // from the start of glibc's block to the user pointer
  std::uint64_t size;    // the user's size | kMagic
};
static_assert(sizeof(Header) == 16);
static_assert(alignof(std::max_align_t) == 16, "glibc's malloc must align to 16 bytes");
constexpr std::size_t kHeader = sizeof(Header);
constexpr std::uint64_t kMagic = std::uint64_t(0x4b45) << kGenShift;  // "KE"
constexpr std::uint64_t kMaxSize = kLiveMask - 4096;  // room for the header and padding
constexpr std::size_t kMaxAlign = std::size_t(1) << 31;

inline Header* header_of(void* p) {
  return reinterpret_cast<Header*>(static_cast<char*>(p) - kHeader);
}
inline bool ours(const Header* h) { return (h->size & ~kLiveMask) == kMagic; }
inline std::uint64_t size_of(const Header* h) { return h->size & kLiveMask; }

inline void* finish(void* base, std::size_t offset, std::size_t size) {
  char* user = static_cast<char*>(base) + offset;
  Header* h = header_of(user);
  std::uint32_t tag = t_tag;
  h->tag = tag;
  h->offset = static_cast<std::uint32_t>(offset);
  h->size = size | kMagic;
  debit(tag, size);
  return user;
}

void* allocate(std::size_t size) noexcept {
  if (size > kMaxSize) {
    errno = ENOMEM;
    return nullptr;
  }
  void* base = __libc_malloc(size + kHeader);
  return base ? finish(base, kHeader, size) : nullptr;
}

// `align` a power of two.
void* allocate_aligned(std::size_t align, std::size_t size) noexcept {
  if (align <= kHeader) return allocate(size);  // glibc's blocks are 16-aligned, so is base + 16
  if (align > kMaxAlign || size > kMaxSize) {
    errno = ENOMEM;
    return nullptr;
  }
  // The header sits in the first `align` bytes, which keeps the user pointer aligned.
  void* base = __libc_memalign(align, size + align);
  return base ? finish(base, align, size) : nullptr;
}

void* allocate_zeroed(std::size_t n, std::size_t m) noexcept {
  std::size_t size;
  if (__builtin_mul_overflow(n, m, &size) || size > kMaxSize) {
    errno = ENOMEM;
    return nullptr;
  }
  // glibc's calloc, not malloc and memset: a large block comes zeroed from mmap untouched.
  void* base = __libc_calloc(1, size + kHeader);
  return base ? finish(base, kHeader, size) : nullptr;
}

void release(void* p) noexcept {
  if (!p) return;
  Header* h = header_of(p);
  if (!ours(h)) {
    __libc_free(p);
    return;
  }
  credit(h->tag, size_of(h));
  __libc_free(static_cast<char*>(p) - h->offset);
}

// A resize is an allocation by the running node and a free of the old block: the block moves
// to the node that grew it (as vector growth through operator new does), the old size is
// credited to whoever allocated it.
void* reallocate(void* p, std::size_t size) noexcept {
  if (!p) return allocate(size);
  Header* h = header_of(p);
  if (!ours(h)) return __libc_realloc(p, size);
  if (size == 0) {  // glibc's realloc(p, 0) frees and returns null
    release(p);
    return nullptr;
  }
  if (size > kMaxSize) {
    errno = ENOMEM;
    return nullptr;
  }
  const std::uint32_t old_tag = h->tag;
  const std::uint64_t old_size = size_of(h);
  if (h->offset == kHeader) {
    void* base = __libc_realloc(static_cast<char*>(p) - kHeader, size + kHeader);
    if (!base) return nullptr;  // the old block is untouched and still counted
    credit(old_tag, old_size);
    return finish(base, kHeader, size);
  }
  // An over-aligned block: realloc keeps only malloc's alignment, as glibc's does.
  void* q = allocate(size);
  if (!q) return nullptr;
  std::memcpy(q, p, old_size < size ? old_size : size);
  release(p);
  return q;
}

std::size_t usable_size(void* p) noexcept {
  if (!p) return 0;
  Header* h = header_of(p);
  if (ours(h)) return size_of(h);
  // glibc's own block (see the top): ask glibc, found once, after us in the lookup order.
  static std::atomic<void*> libc_usable{nullptr};
  void* fn = libc_usable.load(std::memory_order_acquire);
  if (!fn) {
    fn = dlsym(RTLD_NEXT, "malloc_usable_size");
    libc_usable.store(fn, std::memory_order_release);
  }
  return fn ? reinterpret_cast<std::size_t (*)(void*)>(fn)(p) : 0;
}

void* allocate_or_throw(std::size_t size, std::size_t align) {
  for (;;) {
    if (void* p = align ? allocate_aligned(align, size) : allocate(size)) return p;
    std::new_handler handler = std::get_new_handler();
    if (!handler) throw std::bad_alloc();
    handler();
  }
}

// glibc's heap thresholds. By default glibc gives the free top of a heap back to the kernel
// once it passes trim_threshold (128 KiB at first), and maps blocks of mmap_threshold and over
// (128 KiB at first) on their own; freeing such a block raises mmap_threshold to its size, up
// to 32 MiB on 64-bit, and trim_threshold to twice that. A stream of blocks freed in another
// order than they were allocated, or on another thread, keeps pushing a heap's top past its
// threshold: each such free hands pages back (madvise in a thread's heap, brk in the main
// one) and the next allocations fault them in again, zeroed. DDS samples are such a stream:
// Cyclone DDS allocates each on its receive thread, and an image that views one frees it on
// the node's thread once its last view goes; at 25 kB the faults took a third or more of the
// subscriber's CPU (README, "Drone and ground over DDS" in Measured here). So
// libkestrel starts glibc where its rule ends: blocks up to 32 MiB come from the heaps, and a
// heap keeps up to 64 MiB free at its top for the next ones, as a real-time process wants:
// what a run once used stays resident rather than being faulted in again (rss_bytes shows
// it). Setting either stops glibc adjusting both. Where the environment sets a threshold
// (GLIBC_TUNABLES, MALLOC_*_), both are the user's and glibc keeps them; the run report says
// which (process.heap).
constexpr std::size_t kTrimThreshold = std::size_t(64) << 20;
constexpr std::size_t kMmapThreshold = std::size_t(32) << 20;  // where glibc's rule stops

bool thresholds_set_by_environment() {
  if (const char* t = std::getenv("GLIBC_TUNABLES")) {
    if (std::strstr(t, "glibc.malloc.trim_threshold") ||
        std::strstr(t, "glibc.malloc.mmap_threshold"))
      return true;
  }
  return std::getenv("MALLOC_TRIM_THRESHOLD_") || std::getenv("MALLOC_MMAP_THRESHOLD_");
}

HeapPolicy set_heap_policy() {
  if (thresholds_set_by_environment()) return {"environment"};
  // mallopt answers 1 when it took the value.
  if (mallopt(M_MMAP_THRESHOLD, int(kMmapThreshold)) != 1 ||
      mallopt(M_TRIM_THRESHOLD, int(kTrimThreshold)) != 1)
    return {"glibc"};  // not expected of glibc: its defaults stay
  return {"kestrel", kTrimThreshold, kMmapThreshold};
}

// At load, among libkestrel's constructors, before main and before any node; heap_policy()
// sets them first if another constructor asks before this one runs.
__attribute__((constructor)) void set_heap_policy_at_load() { heap_policy(); }

#endif  // KESTREL_NO_ALLOC_HOOKS

}  // namespace

HeapPolicy heap_policy() {
#ifdef KESTREL_NO_ALLOC_HOOKS
  return {"sanitizer"};
#else
  static const HeapPolicy policy = set_heap_policy();  // once, whoever asks first
  return policy;
#endif
}

std::uint32_t new_tag(const std::string& node) {
  std::lock_guard lock(g_tags_mu);
  std::uint32_t slot;
  if (g_released_count > 0) {
    slot = g_released[--g_released_count];
  } else if (g_next_fresh < kMaxTags) {
    slot = g_next_fresh++;
  } else {
    throw Error(ErrorCode::kUsage,
                "node '" + node + "': memory accounting cannot take another node: " +
                    std::to_string(kMaxTags - 1) +
                    " nodes of pipelines not yet destroyed are accounted already, the most at "
                    "once; destroy the pipelines that have ended before loading more");
  }
  return slot | std::uint32_t(g_generation[slot]) << 16;
}

void ensure_room(std::size_t nodes, const std::string& graph) {
  std::lock_guard lock(g_tags_mu);
  const std::size_t held = g_next_fresh - 1 - g_released_count;
  const std::size_t room = kMaxTags - 1 - held;
  if (nodes <= room) return;
  throw Error(ErrorCode::kUsage,
              (graph.empty() ? "the graph" : "graph '" + graph + "'") + " has " +
                  std::to_string(nodes) + " nodes, but memory accounting has room for " +
                  std::to_string(room) + " more: " + std::to_string(held) +
                  " nodes of pipelines not yet destroyed are accounted, and " +
                  std::to_string(kMaxTags - 1) +
                  " is the most at once; destroy the pipelines that have ended first");
}

void release_tag(std::uint32_t tag) {
  std::uint32_t slot = slot_of(tag);
  if (slot == 0) return;
  std::lock_guard lock(g_tags_mu);
  std::uint16_t gen = ++g_generation[slot];  // wraps after 65536 reuses of one slot
  Counters& c = g_counters[slot];
  // First the generation, so that from here on frees of the old owner's blocks are ignored;
  // then the totals, which nothing updates until the slot's next node runs.
  c.state.store(std::uint64_t(gen) << kGenShift, std::memory_order_relaxed);
  c.alloc_bytes.store(0, std::memory_order_relaxed);
  c.alloc_count.store(0, std::memory_order_relaxed);
  c.peak.store(0, std::memory_order_relaxed);
  c.helper_cpu_ns.store(0, std::memory_order_relaxed);
  g_released[g_released_count++] = static_cast<std::uint16_t>(slot);
}

std::uint32_t tags_in_use() {
  std::lock_guard lock(g_tags_mu);
  return g_next_fresh - 1 - g_released_count;
}

TagTotals read(std::uint32_t tag) {
  const Counters& c = g_counters[slot_of(tag)];
  return {c.alloc_bytes.load(std::memory_order_relaxed),
          c.alloc_count.load(std::memory_order_relaxed),
          live_of_state(c.state.load(std::memory_order_relaxed)),
          c.peak.load(std::memory_order_relaxed),
          c.helper_cpu_ns.load(std::memory_order_relaxed)};
}

void add_helper_cpu(std::uint32_t tag, std::uint64_t ns) {
  if (slot_of(tag) == 0) return;
  g_counters[slot_of(tag)].helper_cpu_ns.fetch_add(ns, std::memory_order_relaxed);
}

bool active() { return g_active.load(std::memory_order_relaxed); }

}  // namespace kestrel::detail::mem

#ifndef KESTREL_NO_ALLOC_HOOKS
namespace mem = kestrel::detail::mem;

// The malloc family, exported (libkestrel hides everything else). glibc declares these
// noexcept in C++; the definitions must agree.
extern "C" {

KESTREL_MEM_API void* malloc(std::size_t n) noexcept {
  // The first allocation of the process comes here when we are its allocator.
  if (!mem::g_active.load(std::memory_order_relaxed))
    mem::g_active.store(true, std::memory_order_relaxed);
  return mem::allocate(n);
}

KESTREL_MEM_API void free(void* p) noexcept { mem::release(p); }

KESTREL_MEM_API void* calloc(std::size_t n, std::size_t m) noexcept {
  return mem::allocate_zeroed(n, m);
}

KESTREL_MEM_API void* realloc(void* p, std::size_t n) noexcept { return mem::reallocate(p, n); }

// glibc's calls realloc, but being ours for certain costs four lines.
KESTREL_MEM_API void* reallocarray(void* p, std::size_t n, std::size_t m) noexcept {
  std::size_t size;
  if (__builtin_mul_overflow(n, m, &size)) {
    errno = ENOMEM;
    return nullptr;
  }
  return mem::reallocate(p, size);
}

KESTREL_MEM_API int posix_memalign(void** out, std::size_t align, std::size_t n) noexcept {
  if (align % sizeof(void*) != 0 || !std::has_single_bit(align)) return EINVAL;
  int saved = errno;  // posix_memalign reports through its result, errno is left alone
  void* p = mem::allocate_aligned(align, n);
  errno = saved;
  if (!p) return ENOMEM;
  *out = p;
  return 0;
}

KESTREL_MEM_API void* aligned_alloc(std::size_t align, std::size_t n) noexcept {
  if (!std::has_single_bit(align)) {  // C17: a valid alignment, a power of two
    errno = EINVAL;
    return nullptr;
  }
  return mem::allocate_aligned(align, n);
}

KESTREL_MEM_API void* memalign(std::size_t align, std::size_t n) noexcept {
  // glibc rounds an alignment that is not a power of two up to one.
  if (align > mem::kMaxAlign) {
    errno = EINVAL;
    return nullptr;
  }
  return mem::allocate_aligned(std::bit_ceil(align), n);
}

KESTREL_MEM_API void* valloc(std::size_t n) noexcept {
  return mem::allocate_aligned(std::size_t(getpagesize()), n);
}

KESTREL_MEM_API void* pvalloc(std::size_t n) noexcept {
  std::size_t page = std::size_t(getpagesize());
  std::size_t rounded;
  if (__builtin_add_overflow(n, page - 1, &rounded)) {
    errno = ENOMEM;
    return nullptr;
  }
  return mem::allocate_aligned(page, rounded & ~(page - 1));
}

KESTREL_MEM_API std::size_t malloc_usable_size(void* p) noexcept { return mem::usable_size(p); }

}  // extern "C"

using mem::allocate_or_throw;
using mem::release;

// The replaceable global allocation functions ([new.delete]), all of them, so that every
// pair matches.
KESTREL_MEM_API void* operator new(std::size_t n) { return allocate_or_throw(n, 0); }
KESTREL_MEM_API void* operator new[](std::size_t n) { return allocate_or_throw(n, 0); }
KESTREL_MEM_API void* operator new(std::size_t n, const std::nothrow_t&) noexcept {
  return mem::allocate(n);
}
KESTREL_MEM_API void* operator new[](std::size_t n, const std::nothrow_t&) noexcept {
  return mem::allocate(n);
}
KESTREL_MEM_API void* operator new(std::size_t n, std::align_val_t a) {
  return allocate_or_throw(n, static_cast<std::size_t>(a));
}
KESTREL_MEM_API void* operator new[](std::size_t n, std::align_val_t a) {
  return allocate_or_throw(n, static_cast<std::size_t>(a));
}
KESTREL_MEM_API void* operator new(std::size_t n, std::align_val_t a,
                                   const std::nothrow_t&) noexcept {
  return mem::allocate_aligned(static_cast<std::size_t>(a), n);
}
KESTREL_MEM_API void* operator new[](std::size_t n, std::align_val_t a,
                                     const std::nothrow_t&) noexcept {
  return mem::allocate_aligned(static_cast<std::size_t>(a), n);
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
