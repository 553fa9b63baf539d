// Logging: a node's own logger (NodeLog, prefixed with its id and type, with a level of its
// own) and the free kestrel::log for code that is not a node. Both write to the runner's log
// (its sinks, its file).
#pragma once

#include <atomic>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "kestrel/api.hpp"

namespace kestrel {

/// Severity of a log line, lowest first. As a level (what is shown), kOff shows nothing.
enum class LogLevel { kTrace, kDebug, kInfo, kWarn, kError, kOff };

/// "trace", "debug", "info", "warn", "error" or "off": the names graph files, `--set` and
/// `--log-level` use.
KESTREL_API const char* log_level_name(LogLevel level);
/// The level named `name` (one of log_level_name's), or nullopt.
KESTREL_API std::optional<LogLevel> parse_log_level(std::string_view name);
/// Every level name, trace to off (for messages and the schema).
KESTREL_API const std::vector<std::string>& log_level_names();

/// The runner's level: what the free kestrel::log and core's own lines show.
KESTREL_API LogLevel global_log_level();

/// Writes `message` to the runner's log at `level`, without a node prefix: for code that is
/// not a node (a plugin's shared helpers, a tool). Nodes use their NodeLog. Thread-safe; cheap
/// when the level is off.
/// @code
/// kestrel::log(kestrel::LogLevel::kWarn, "glvq_model: 'm.json' has no training record");
/// @endcode
KESTREL_API void log(LogLevel level, std::string_view message);

/// Whether a message at `level` would be written by kestrel::log (to skip building it).
KESTREL_API bool log_enabled(LogLevel level);

/// The logger of one node: every line it writes starts with the node's id and type, as
/// errors name nodes, so that `grep "node 'camera'"` finds the node's log lines and its
/// errors alike:
///
///     [12:00:01.234] [debug] node 'camera' (video): opened 'clip.mp4', 640x480 at 30 fps
///
/// Its level is the node's own: set by the graph (`"log_level": "debug"` on the node),
/// `--set camera.log_level=debug`, `kestrel run --log-level camera=debug` or, while the graph
/// runs, Pipeline::set_log_level; otherwise the runner's level when the graph loads. A level
/// finer than the runner's shows that node's lines and no one else's; "off" silences it.
///
/// A node gets it from Params::log() in configure and from Context::log() in start, process
/// and stop (context().log()); the two are the same object, shared by the sibling contexts of
/// a reentrant node. Every method is safe from any thread; the level may change while other
/// threads log.
/// @code
/// void configure(const kestrel::Params& p) override {
///   p.log().debug("threshold " + std::to_string(p.get<int>("low")));
/// }
/// void process(kestrel::Context& ctx) override {
///   if (ctx.log().enabled(kestrel::LogLevel::kTrace))  // skip building a costly line
///     ctx.log().trace("seq " + std::to_string(ctx.header().seq) + ": " + points.dump());
/// }
/// @endcode
class KESTREL_API NodeLog {
 public:
  /// `level` unset: global_log_level() now.
  NodeLog(std::string node_id, std::string type, std::optional<LogLevel> level = std::nullopt);
  NodeLog(const NodeLog&) = delete;
  NodeLog& operator=(const NodeLog&) = delete;

  void trace(std::string_view message) const { log(LogLevel::kTrace, message); }
  void debug(std::string_view message) const { log(LogLevel::kDebug, message); }
  void info(std::string_view message) const { log(LogLevel::kInfo, message); }
  void warn(std::string_view message) const { log(LogLevel::kWarn, message); }
  void error(std::string_view message) const { log(LogLevel::kError, message); }
  /// Writes `message` at `level`, prefixed, when enabled(level). Never throws: a sink that
  /// fails loses the line, not the node's call.
  void log(LogLevel level, std::string_view message) const {
    if (enabled(level)) write(level, message);
  }

  /// Whether a line at `level` would be written: one relaxed atomic load.
  bool enabled(LogLevel level) const {
    return level != LogLevel::kOff && level >= level_.load(std::memory_order_relaxed);
  }
  LogLevel level() const { return level_.load(std::memory_order_relaxed); }
  /// Takes effect for the next line any thread writes.
  void set_level(LogLevel level) { level_.store(level, std::memory_order_relaxed); }

  const std::string& node_id() const { return node_id_; }
  const std::string& type() const { return type_; }
  /// What every line starts with: "node 'camera' (video): ".
  const std::string& prefix() const { return prefix_; }

 private:
  void write(LogLevel level, std::string_view message) const;

  std::string node_id_, type_, prefix_;
  std::atomic<LogLevel> level_;
};

}  // namespace kestrel
