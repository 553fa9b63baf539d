// executor.cpus: the cores a graph's run may use, for every thread of the process. On a small
// board the vision graph is kept off the cores the flight stack or a DDS peer runs on, and two
// processes that trade samples stop taking each other's cores and caches.
#pragma once

#include <sched.h>
#include <sys/types.h>

#include <string>
#include <utility>
#include <vector>

namespace kestrel::detail {

/// The highest cpu number executor.cpus takes, as taskset -c numbers them (a cpu_set_t's).
inline constexpr int kMaxCpu = CPU_SETSIZE - 1;

/// Pins every thread of this process to `cpus` for its lifetime; threads started meanwhile
/// (executor workers, a node's middleware threads, OpenCV's workers on their first parallel
/// region) inherit the pin from the thread that starts them and keep it. OpenCV's parallel
/// regions use no more threads than the cpus listed meanwhile. The threads it pinned that are
/// still in the process get their own masks back when it goes, and OpenCV its thread count.
/// One at a time in a process.
class CpuPin {
 public:
  /// Throws a graph Error starting with `where` (the graph file and the key's place in it) if
  /// a cpu is not one the calling thread may run on (taskset, a cgroup cpuset), another pin
  /// is in place, or the kernel refuses one; nothing stays pinned then. An empty `cpus` pins
  /// nothing.
  CpuPin(const std::vector<int>& cpus, const std::string& where);
  ~CpuPin() { restore(); }
  CpuPin(const CpuPin&) = delete;
  CpuPin& operator=(const CpuPin&) = delete;

 private:
  void restore() noexcept;

  std::vector<std::pair<pid_t, cpu_set_t>> saved_;  // each thread pinned, and its old mask
  bool owns_ = false;                               // this one holds the process's pin
  int cv_threads_before_ = 0, cv_threads_set_ = 0;  // OpenCV's, and ours (0: left alone)
};

/// `cpus` as taskset writes a list, ascending: "0-3,6".
std::string cpu_list(std::vector<int> cpus);

}  // namespace kestrel::detail
