#include "kestrel/log.hpp"

#include <spdlog/spdlog.h>

namespace kestrel {
namespace {

spdlog::level::level_enum to_spdlog(LogLevel level) {
  switch (level) {
    case LogLevel::kDebug:
      return spdlog::level::debug;
    case LogLevel::kInfo:
      return spdlog::level::info;
    case LogLevel::kWarn:
      return spdlog::level::warn;
    case LogLevel::kError:
      return spdlog::level::err;
  }
  return spdlog::level::info;
}

}  // namespace

void log(LogLevel level, std::string_view message) { spdlog::log(to_spdlog(level), "{}", message); }

bool log_enabled(LogLevel level) { return spdlog::should_log(to_spdlog(level)); }

}  // namespace kestrel
