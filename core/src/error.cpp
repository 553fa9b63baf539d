#include "kestrel/error.hpp"

namespace kestrel {

const char* to_string(ErrorCode code) {
  switch (code) {
    case ErrorCode::kUsage:
      return "usage";
    case ErrorCode::kGraph:
      return "graph";
    case ErrorCode::kParam:
      return "param";
    case ErrorCode::kPlugin:
      return "plugin";
    case ErrorCode::kNode:
      return "node";
    case ErrorCode::kIo:
      return "io";
    case ErrorCode::kInternal:
      return "internal";
  }
  return "unknown";
}

Error::Error(ErrorCode code, const std::string& message)
    : std::runtime_error(message), code_(code) {}

// Out of line so the vtable and type info live in the core library, shared by every plugin.
Error::~Error() = default;

}  // namespace kestrel
