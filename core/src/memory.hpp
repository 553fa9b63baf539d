// Memory attribution: every allocation is debited to the node running on the allocating
// thread (a thread-local tag), and stays debited to it when another node frees it.
#pragma once

#include <atomic>
#include <cstdint>

namespace kestrel::detail::mem {

inline constexpr std::uint32_t kMaxTags = 4096;  // tag 0: not inside any node

struct TagTotals {
  std::uint64_t alloc_bytes = 0, alloc_count = 0;
  std::int64_t live_bytes = 0, peak_live_bytes = 0;
};

/// A fresh tag for a node (tags are never reused, so a late free cannot hit another node).
std::uint32_t new_tag();
/// The tag debited for allocations made on this thread from now on; returns the previous.
std::uint32_t set_current(std::uint32_t tag);
TagTotals read(std::uint32_t tag);
/// Whether Kestrel's operator new is the process's (a sanitizer's replaces it).
bool active();
/// Installs the counting cv::MatAllocator as OpenCV's default (idempotent).
void install_mat_allocator();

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
