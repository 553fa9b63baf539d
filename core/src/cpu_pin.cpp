#include "cpu_pin.hpp"

#include <dirent.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <opencv2/core/utility.hpp>

#include "kestrel/error.hpp"

namespace kestrel::detail {
namespace {

// One pin at a time in a process: a second would check its cpus against the first's mask and
// undo it when it ended.
std::atomic<bool> g_pinned{false};

// The ids of this process's threads now, from /proc/self/task.
std::vector<pid_t> thread_ids(const std::string& where) {
  std::unique_ptr<DIR, int (*)(DIR*)> dir(opendir("/proc/self/task"), closedir);
  if (!dir) {
    throw Error(
        ErrorCode::kGraph,
        where + "cannot list this process's threads (/proc/self/task): " + std::strerror(errno));
  }
  std::vector<pid_t> ids;
  while (dirent* e = readdir(dir.get())) {
    char* end = nullptr;
    const long id = std::strtol(e->d_name, &end, 10);
    if (end != e->d_name && *end == '\0' && id > 0) ids.push_back(static_cast<pid_t>(id));
  }
  return ids;
}

std::vector<int> cpus_of(const cpu_set_t& set) {
  std::vector<int> cpus;
  for (int c = 0; c < CPU_SETSIZE; ++c) {
    if (CPU_ISSET(c, &set)) cpus.push_back(c);
  }
  return cpus;
}

}  // namespace

std::string cpu_list(std::vector<int> cpus) {
  std::sort(cpus.begin(), cpus.end());
  std::string out;
  for (std::size_t i = 0; i < cpus.size();) {
    std::size_t j = i;
    while (j + 1 < cpus.size() && cpus[j + 1] == cpus[j] + 1) ++j;
    out += (out.empty() ? "" : ",") + std::to_string(cpus[i]);
    if (j > i) out += "-" + std::to_string(cpus[j]);
    i = j + 1;
  }
  return out;
}

CpuPin::CpuPin(const std::vector<int>& cpus, const std::string& where) {
  if (cpus.empty()) return;
  const std::string at = where + ": executor.cpus: ";
  if (g_pinned.exchange(true)) {
    throw Error(ErrorCode::kGraph,
                at + "another graph of this process runs pinned; one pinned run at a time");
  }
  owns_ = true;
  try {
    // What this process may use: the calling thread's mask, which taskset and the cgroup's
    // cpuset bound and which the threads it starts inherit.
    cpu_set_t allowed;
    CPU_ZERO(&allowed);
    if (sched_getaffinity(0, sizeof allowed, &allowed) != 0)
      throw Error(ErrorCode::kGraph,
                  at + "cannot read this thread's cores: " + std::strerror(errno));
    cpu_set_t want;
    CPU_ZERO(&want);
    for (int c : cpus) {
      if (c < 0 || c > kMaxCpu || !CPU_ISSET(c, &allowed)) {
        throw Error(ErrorCode::kGraph, at + "cpu " + std::to_string(c) +
                                           " is not one this process may run on (its thread "
                                           "may use " +
                                           cpu_list(cpus_of(allowed)) + ")");
      }
      CPU_SET(c, &want);
    }
    // A thread that starts while the list is read inherits its starter's mask, which may be
    // the old one: passes go on until one finds every listed thread pinned already.
    for (bool changed = true; changed;) {
      changed = false;
      for (pid_t tid : thread_ids(at)) {
        cpu_set_t now;
        CPU_ZERO(&now);
        if (sched_getaffinity(tid, sizeof now, &now) != 0) {
          if (errno == ESRCH) continue;  // it has ended
          throw Error(ErrorCode::kGraph, at + "cannot read thread " + std::to_string(tid) +
                                             "'s cores: " + std::strerror(errno));
        }
        if (CPU_EQUAL(&now, &want)) continue;
        // Saved first, so that restore() gives it back if setting it is what fails next.
        if (std::none_of(saved_.begin(), saved_.end(),
                         [&](const auto& s) { return s.first == tid; }))
          saved_.emplace_back(tid, now);
        if (sched_setaffinity(tid, sizeof want, &want) != 0) {
          if (errno == ESRCH) continue;
          throw Error(ErrorCode::kGraph, at + "cannot pin thread " + std::to_string(tid) +
                                             " to cpus " + cpu_list(cpus) + ": " +
                                             std::strerror(errno));
        }
        changed = true;
      }
    }
    // OpenCV's regions on no more threads than the cores listed: workers beyond them would
    // only take turns on those cores, each region waking them all. A lower count the process
    // set stays.
    cv_threads_before_ = cv::getNumThreads();
    if (cv_threads_before_ > static_cast<int>(cpus.size())) {
      cv::setNumThreads(static_cast<int>(cpus.size()));
      cv_threads_set_ = static_cast<int>(cpus.size());
    }
  } catch (...) {
    restore();
    throw;
  }
}

void CpuPin::restore() noexcept {
  if (!owns_) return;
  // Only threads still in this process: an id that ended may be another's by now.
  std::vector<pid_t> live;
  try {
    live = thread_ids("");
  } catch (...) {
    live.clear();  // none can be told apart from a stranger: none gets its mask back
  }
  for (const auto& [tid, old] : saved_) {
    if (std::find(live.begin(), live.end(), tid) != live.end())
      sched_setaffinity(tid, sizeof old, &old);
  }
  saved_.clear();
  // OpenCV's count back, unless someone set another meanwhile.
  if (cv_threads_set_ > 0) {
    try {
      if (cv::getNumThreads() == cv_threads_set_) cv::setNumThreads(cv_threads_before_);
    } catch (...) {  // OpenCV's error: the pin's count stays, which costs only speed
    }
    cv_threads_set_ = 0;
  }
  owns_ = false;
  g_pinned.store(false);
}

}  // namespace kestrel::detail
