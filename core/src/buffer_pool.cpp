#include "kestrel/buffer_pool.hpp"

#include "context_access.hpp"
#include "memory.hpp"

namespace kestrel::detail {

PoolSlot* PortPool::pop() {
  std::lock_guard lock(mu_);
  ++out_;
  return free_count_ > 0 ? free_[--free_count_] : nullptr;
}

void PortPool::cancel_take() noexcept {
  bool last;
  {
    std::lock_guard lock(mu_);
    --out_;
    last = !open_ && out_ == 0;
  }
  if (last) delete this;
}

// Runs on the thread that dropped the last reference, after the shared_ptr's control block
// is destroyed: nothing touches the slot's block any more.
void PortPool::give_back(PoolSlot* s) noexcept {
  bool last = false;
  {
    std::lock_guard lock(mu_);
    if (open_ && free_count_ < kMaxFree) {
      free_[free_count_++] = s;
      s = nullptr;
    }
    --out_;
    last = !open_ && out_ == 0;
  }
  if (s) s->destroy(s);  // outside the lock: a payload's destructor may be long
  if (last) delete this;
}

void PortPool::close() noexcept {
  PoolSlot* drop[kMaxFree];
  std::uint32_t n;
  bool last;
  {
    std::lock_guard lock(mu_);
    open_ = false;
    n = free_count_;
    for (std::uint32_t i = 0; i < n; ++i) drop[i] = free_[i];
    free_count_ = 0;
    last = out_ == 0;
  }
  for (std::uint32_t i = 0; i < n; ++i) drop[i]->destroy(drop[i]);
  if (last) delete this;
}

std::uint32_t PortPool::free_count() const {
  std::lock_guard lock(mu_);
  return free_count_;
}

AllocationCount::AllocationCount()
    : tag_(mem::new_tag("allocation count")), prev_(mem::set_current(tag_)) {}

AllocationCount::~AllocationCount() {
  mem::set_current(prev_);
  mem::release_tag(tag_);
}

std::uint64_t AllocationCount::count() const { return mem::read(tag_).alloc_count; }

bool AllocationCount::active() { return mem::active(); }

}  // namespace kestrel::detail
