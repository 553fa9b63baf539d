#include "kestrel/log.hpp"

#include <spdlog/sinks/sink.h>
#include <spdlog/spdlog.h>

#include <cstdio>

namespace kestrel {
namespace {

spdlog::level::level_enum to_spdlog(LogLevel level) {
  switch (level) {
    case LogLevel::kTrace:
      return spdlog::level::trace;
    case LogLevel::kDebug:
      return spdlog::level::debug;
    case LogLevel::kInfo:
      return spdlog::level::info;
    case LogLevel::kWarn:
      return spdlog::level::warn;
    case LogLevel::kError:
      return spdlog::level::err;
    case LogLevel::kOff:
      return spdlog::level::off;
  }
  return spdlog::level::info;
}

LogLevel from_spdlog(spdlog::level::level_enum level) {
  switch (level) {
    case spdlog::level::trace:
      return LogLevel::kTrace;
    case spdlog::level::debug:
      return LogLevel::kDebug;
    case spdlog::level::info:
      return LogLevel::kInfo;
    case spdlog::level::warn:
      return LogLevel::kWarn;
    case spdlog::level::err:
    case spdlog::level::critical:
      return LogLevel::kError;
    default:
      return LogLevel::kOff;
  }
}

}  // namespace

const std::vector<std::string>& log_level_names() {
  static const std::vector<std::string> names = {"trace", "debug", "info", "warn", "error", "off"};
  return names;
}

const char* log_level_name(LogLevel level) {
  return log_level_names()[static_cast<std::size_t>(level)].c_str();
}

std::optional<LogLevel> parse_log_level(std::string_view name) {
  const auto& names = log_level_names();
  for (std::size_t i = 0; i < names.size(); ++i) {
    if (names[i] == name) return static_cast<LogLevel>(i);
  }
  return std::nullopt;
}

LogLevel global_log_level() { return from_spdlog(spdlog::default_logger_raw()->level()); }

void log(LogLevel level, std::string_view message) { spdlog::log(to_spdlog(level), "{}", message); }

bool log_enabled(LogLevel level) { return spdlog::should_log(to_spdlog(level)); }

NodeLog::NodeLog(std::string node_id, std::string type, std::optional<LogLevel> level)
    : node_id_(std::move(node_id)),
      type_(std::move(type)),
      // The wording of errors ("node 'slice' (type 'gray_slice') failed ..."), shortened: one
      // grep for "node 'slice'" finds what the node logged and what went wrong with it.
      prefix_("node '" + node_id_ + "'" + (type_.empty() ? "" : " (" + type_ + ")") + ": "),
      level_(level.value_or(global_log_level())) {}

// The default logger's level is the runner's (--log-level LEVEL): it keeps out core's debug
// lines and those of every node without a level of its own, so it cannot also be the gate of
// a node set finer than it (--log-level info --log-level camera=debug). The node's level is
// that gate, checked in log(); the line then goes to the logger's sinks directly, as
// logger::log would once past its level check. Each sink still applies its own level (they
// are at trace unless someone set one, say a file sink at warn), and the logger's flush level.
void NodeLog::write(LogLevel level, std::string_view message) const {
  try {
    spdlog::logger* logger = spdlog::default_logger_raw();
    std::string line;
    line.reserve(prefix_.size() + message.size());
    line.append(prefix_).append(message);
    const spdlog::level::level_enum lvl = to_spdlog(level);
    spdlog::details::log_msg msg(logger->name(), lvl, line);
    for (const auto& sink : logger->sinks()) {
      if (sink->should_log(lvl)) sink->log(msg);
    }
    if (lvl >= logger->flush_level() && logger->flush_level() != spdlog::level::off)
      logger->flush();
  } catch (const std::exception& e) {
    // A full disk or a closed terminal: the line is lost, the node's call goes on.
    std::fprintf(stderr, "kestrel: a log line of node '%s' was lost: %s\n", node_id_.c_str(),
                 e.what());
  }
}

}  // namespace kestrel
