// Logging for nodes: messages go to the runner's log (its level, its file), tagged by the caller.
#pragma once

#include <string_view>

#include "kestrel/api.hpp"

namespace kestrel {

enum class LogLevel { kDebug, kInfo, kWarn, kError };

/// Writes `message` to the runner's log at `level`. Thread-safe; cheap when the level is off.
/// @code
/// kestrel::log(kestrel::LogLevel::kWarn, "image_folder 'data': skipped unreadable a.png");
/// @endcode
KESTREL_API void log(LogLevel level, std::string_view message);

/// Whether a message at `level` would be written (to skip building an expensive one).
KESTREL_API bool log_enabled(LogLevel level);

}  // namespace kestrel
