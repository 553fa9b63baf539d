// Loading a graph, running it, tapping its ports and reading what was measured.
#pragma once

#include <cstdint>
#include <filesystem>
#include <functional>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "kestrel/api.hpp"
#include "kestrel/graph.hpp"
#include "kestrel/log.hpp"
#include "kestrel/packet.hpp"
#include "kestrel/registry.hpp"
#include "kestrel/stats.hpp"

namespace kestrel {

/// Called with every packet a tapped output emits, on the producing node's thread.
using TapFn = std::function<void(const Packet&)>;

struct RunOptions {
  std::optional<std::string> executor;  ///< overrides the graph's executor kind
  std::optional<std::uint64_t> frames;  ///< stop each source after this many ticks
  std::optional<double> duration_s;     ///< stop sources after this long
  double stats_interval_s = 5;          ///< time-series sample and log line period; 0: none
  bool accounting = true;  ///< per-node CPU, memory and latency (benchmarks turn it off)
  bool trace = false;      ///< record every process call for RunResult::trace
};

/// What one run did.
struct KESTREL_API RunResult {
  bool ok = true;
  std::string error;             ///< the first failure, naming the node; empty when ok
  bool stopped = false;          ///< ended by request_stop (a signal) rather than end of stream
  bool aborted = false;          ///< request_abort came: queued packets were discarded
  std::int64_t wall_ns = 0;      ///< from the first tick to the last node closed
  std::string executor;          ///< which executor ran
  std::vector<NodeStats> nodes;  ///< in graph-file order
  ProcessStats process;
  std::vector<Sample> series;      ///< one sample per stats interval, and one at the end
  std::vector<ParamChange> param_changes;  ///< live changes, in the order they were applied
  bool memory_attributed = false;  ///< false where a sanitizer owns operator new
  /// glibc's heap thresholds: "kestrel" (libkestrel set them, bytes below), "environment"
  /// (GLIBC_TUNABLES or MALLOC_*_ set one: the user's then), "sanitizer" or "glibc" (mallopt
  /// refused them).
  std::string heap_policy;
  std::uint64_t heap_trim_threshold = 0, heap_mmap_threshold = 0;
  /// With RunOptions::trace: Chrome Trace Event Format (Perfetto, chrome://tracing), a
  /// complete event per process call on one track per thread, counters for queue depth and
  /// memory at each stats interval.
  nlohmann::json trace;
  const NodeStats* find(const std::string& id) const;
};

/// Why Pipeline::set_param refused a change (the control endpoint answers 404, 409 or 400).
class KESTREL_API ParamRefused : public Error {
 public:
  enum Reason {
    kNotFound,  ///< no such node, or no such param
    kNotLive,   ///< the param is not declared live()
    kBadValue,  ///< the value breaks its type, range, choices, a rule or the node's configure
  };
  ParamRefused(Reason reason, const std::string& message);
  ~ParamRefused() override;
  Reason reason() const { return reason_; }

 private:
  Reason reason_;
};

/// A loaded, validated and configured graph ready to run.
///
/// @code
/// auto registry = std::make_shared<kestrel::Registry>();
/// registry->load(kestrel::Registry::search_dirs({}));
/// auto p = kestrel::Pipeline::load("graphs/cap_tracker.json", registry);
/// p->tap("glvq.detections", [](const kestrel::Packet& pk) { /* ... */ });
/// kestrel::RunResult r = p->run({.frames = 100});
/// @endcode
class KESTREL_API Pipeline {
 public:
  /// Parses, applies `sets`, validates, constructs and configures every node. Throws
  /// GraphError for a bad graph and Error(kNode) naming the node whose configure failed.
  static std::unique_ptr<Pipeline> load(const std::filesystem::path& file,
                                        std::shared_ptr<const Registry> registry,
                                        const std::vector<std::string>& sets = {});
  /// The same from a parsed declaration.
  static std::unique_ptr<Pipeline> from_decl(GraphDecl decl,
                                             std::shared_ptr<const Registry> registry,
                                             const std::vector<std::string>& sets = {});
  ~Pipeline();

  /// Calls `fn` with every packet emitted on output "node.port". Throws Error naming the
  /// endpoint when it does not exist. Add taps before run().
  void tap(const std::string& endpoint, TapFn fn);

  /// Runs to end of stream (or the limits in `options`, or request_stop). A pipeline runs once.
  RunResult run(const RunOptions& options = {});

  /// Asks a running pipeline to stop: sources stop ticking, queued packets drain, nodes
  /// close in order. Safe from any thread; idempotent.
  void request_stop();

  /// Stops now (a second signal): as request_stop, and every node stops taking input sets,
  /// so that what is queued is discarded, counted as dropped. A call under way completes;
  /// every started node is still stopped. Safe from any thread; idempotent.
  void request_abort();

  /// Sets the level of node `node`'s log (NodeLog::set_level): from its next line on, on
  /// any thread, also while the pipeline runs. Throws Error(kUsage) naming the node, and the
  /// nearest id, when the graph has no node `node`.
  void set_log_level(const std::string& node, LogLevel level);

  const GraphDecl& decl() const;

  /// Changes param `param` of node `node` while the graph runs (or before): a param its Spec
  /// declares live(), or a source's max_fps. The value is checked as the graph file's would
  /// be (type, range, choices, the rules, and a trial configure of a node made for it), and
  /// is applied between two calls of the node, from its next call on: the node is configured
  /// again with every param. Each change is logged and lands in RunResult::param_changes and,
  /// as the param's value, in the time series. Safe from any thread. Returns
  /// {"node", "param", "from", "to"}; throws ParamRefused saying why, changing nothing.
  /// @code
  /// pipeline->set_param("slice", "high", 120);
  /// @endcode
  nlohmann::json set_param(const std::string& node, const std::string& param,
                           const nlohmann::json& value);
  /// Every node's live params (and a source's max_fps) with their values, changes accepted
  /// included: {"slice": {"low": 0, "high": 120}, ...}. Safe from any thread.
  nlohmann::json live_params() const;

  /// The live counters of every node and of the process in Prometheus text format: safe from
  /// any thread while the pipeline runs (see MetricsServer).
  std::string prometheus() const;

 private:
  Pipeline();
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace kestrel
