// The one interface the executors share: Pipeline::run picks one by its kind, lets it lay out
// the threads the monitor samples, and runs the graph with it. Every executor forms input
// sets, calls, accounts and delivers through the same call path (runtime.hpp); they differ
// only in how they schedule.
#pragma once

#include <memory>
#include <string>
#include <string_view>

#include "runtime.hpp"

namespace kestrel::detail {

class Executor {
 public:
  virtual ~Executor() = default;
  /// Fills g.threads: the threads that will run nodes, each with the nodes it may run.
  virtual void plan_threads(RtGraph& g) = 0;
  /// Runs the started graph until its sources end, a stop or an abort; drains what it can.
  virtual RunResult run(RtGraph& g, RunControl& control, const RunOptions& options) = 0;
};

/// The executor of `kind` ("sequential", "pipelined", "pool"); throws a usage Error for
/// another kind.
std::unique_ptr<Executor> make_executor(const std::string& kind);

std::unique_ptr<Executor> make_sequential();
std::unique_ptr<Executor> make_pipelined();
std::unique_ptr<Executor> make_pool();

/// The cores this process may run on (sched_getaffinity: taskset, cgroup cpusets), at least 1.
std::size_t usable_cores();

}  // namespace kestrel::detail
