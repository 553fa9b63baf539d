// The one error type of Kestrel.
#pragma once

#include <stdexcept>
#include <string>

#include "kestrel/api.hpp"

namespace kestrel {

/// What kind of failure an Error reports; the CLI maps codes to exit status.
enum class ErrorCode {
  kUsage,     ///< bad command-line usage
  kGraph,     ///< the graph file is malformed or inconsistent
  kParam,     ///< a param has the wrong type, range or value
  kPlugin,    ///< a plugin file cannot be loaded or clashes with another
  kNode,      ///< a node failed in configure, start, process or stop
  kIo,        ///< a file could not be read or written
  kInternal,  ///< a bug in Kestrel itself
};

/// Returns a short lowercase name of `code` ("graph", "param", ...).
KESTREL_API const char* to_string(ErrorCode code);

/// An exception carrying a code and a message that names what failed and where (the file,
/// the JSON path, the node id or the port).
class KESTREL_API Error : public std::runtime_error {
 public:
  Error(ErrorCode code, const std::string& message);
  ~Error() override;
  ErrorCode code() const noexcept { return code_; }

 private:
  ErrorCode code_;
};

}  // namespace kestrel
