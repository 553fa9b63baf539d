// Memory attribution: every allocation is debited to the node running on the allocating
// thread (a thread-local tag), and stays debited to it when another node frees it. The whole
// malloc family and operator new go through one path (memory.cpp), so Eigen's, OpenCV's and C
// libraries' blocks count as well as C++ ones.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <string>

namespace kestrel::detail::mem {

/// Tags alive at once (tag 0: not inside any node), so nodes in pipelines not yet destroyed:
/// 16,383, beyond which loading a graph is an error. A tag is 16 bits of slot and 16 of
/// generation: a slot is reused once its pipeline is destroyed, and a late free of a block
/// from an earlier generation is ignored rather than credited to the slot's new owner.
inline constexpr std::uint32_t kMaxTags = 16384;

struct TagTotals {
  std::uint64_t alloc_bytes = 0, alloc_count = 0;
  std::int64_t live_bytes = 0, peak_live_bytes = 0;
  /// CPU time spent for the node on threads other than the one that called it: OpenCV's
  /// parallel_for_ workers (cv_parallel.cpp), while they run the node's loop bodies.
  std::uint64_t helper_cpu_ns = 0;
};

/// The tag of the node running on this thread (0: none). Initial-exec TLS: reading it never
/// calls into the dynamic loader, which could allocate inside an allocation.
extern __attribute__((tls_model("initial-exec"))) thread_local std::uint32_t t_tag;
/// True while this thread debits a tag that other threads may debit at the same time (a
/// parallel_for_ region of a node's call, on its caller and on its workers alike): the totals
/// are then updated by atomic read-modify-writes, not by the single writer's load and store.
extern __attribute__((tls_model("initial-exec"))) thread_local bool t_shared;

/// A fresh tag for node `node` (for the message only), its counters at zero. Throws
/// Error(kUsage) when every slot is held by a node of a pipeline not yet destroyed.
std::uint32_t new_tag(const std::string& node);
/// Throws Error(kUsage) naming the counts when `nodes` more tags cannot be had now (a graph
/// of that many nodes would not load).
void ensure_room(std::size_t nodes, const std::string& graph);
/// Gives the tag's slot back once its node is destroyed (0: nothing to do). Later frees of
/// the node's blocks are ignored.
void release_tag(std::uint32_t tag);
/// Tags held now (for tests).
std::uint32_t tags_in_use();
/// The tag debited for allocations made on this thread from now on; returns the previous.
inline std::uint32_t set_current(std::uint32_t tag) {
  std::uint32_t prev = t_tag;
  t_tag = tag;
  return prev;
}
TagTotals read(std::uint32_t tag);
/// Adds CPU time spent for `tag` by a helper thread (any thread; 0: nothing to do).
void add_helper_cpu(std::uint32_t tag, std::uint64_t ns);
/// Whether Kestrel's malloc is the process's (not where a sanitizer owns the heap).
bool active();

/// glibc's heap thresholds, as libkestrel set them when it was loaded (memory.cpp).
struct HeapPolicy {
  /// "kestrel": libkestrel set the thresholds below; "environment": GLIBC_TUNABLES or a
  /// MALLOC_*_ variable set one, and glibc keeps the user's; "sanitizer": a sanitizer's
  /// allocator has the heap; "glibc": mallopt refused them, glibc's defaults stay.
  const char* policy;
  std::size_t trim_threshold = 0, mmap_threshold = 0;  ///< bytes; 0 but for "kestrel"
};
HeapPolicy heap_policy();

/// Debits allocations on this thread to `tag` for the scope's lifetime.
class TagScope {
 public:
  explicit TagScope(std::uint32_t tag) : prev_(set_current(tag)) {}
  ~TagScope() { set_current(prev_); }
  TagScope(const TagScope&) = delete;
  TagScope& operator=(const TagScope&) = delete;

 private:
  std::uint32_t prev_;
};

}  // namespace kestrel::detail::mem
