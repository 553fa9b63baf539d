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

/// The tag of the node running on this thread (0: none).
extern __attribute__((tls_model("initial-exec"))) thread_local std::uint32_t t_tag;

/// A fresh tag for a node (tags are never reused, so a late free cannot hit another node).
std::uint32_t new_tag();
/// The tag debited for allocations made on this thread from now on; returns the previous.
inline std::uint32_t set_current(std::uint32_t tag) {
  std::uint32_t prev = t_tag;
  t_tag = tag;
  return prev;
}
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
