// `kestrel new-plugin`: the skeleton of an out-of-tree plugin that builds and passes its test.
#pragma once

#include <filesystem>
#include <string>
#include <vector>

#include "kestrel/api.hpp"

namespace kestrel {

/// Writes CMakeLists.txt, src/NAME.cpp (one node), tests/NAME_test.cpp (a harness test),
/// graphs/NAME.json and README.md under `dir`. NAME is a C identifier in lower case. Throws
/// Error naming the file when `dir` already holds one of them; writes nothing then.
/// Returns the files written.
KESTREL_API std::vector<std::filesystem::path> write_plugin_skeleton(
    const std::string& name, const std::filesystem::path& dir);

}  // namespace kestrel
