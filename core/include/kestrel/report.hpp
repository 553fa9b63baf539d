// Run reports: JSON (schemas/report.schema.json), a self-contained HTML page, file output.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>

#include "kestrel/api.hpp"
#include "kestrel/graph.hpp"
#include "kestrel/pipeline.hpp"

namespace kestrel {

/// The run report: {"graph", "process", "nodes": {id: {...totals, "metrics"}}, "series"}.
KESTREL_API nlohmann::json report_json(const RunResult& result, const GraphDecl& graph);

/// A self-contained HTML page (no network, no external script) with plots over time of CPU
/// per node and per core, memory per node and RSS, fps and latency, the node table and the
/// graph drawn. Made from a report as report_json() gives it.
KESTREL_API std::string report_html(const nlohmann::json& report);

/// Writes `content` to `path` through a temporary file beside it, flushed to the disk before
/// it is renamed over `path` (and the folder after), so that `path` is the old file or the
/// new one, never part of one, even after a full disk or a crash. Throws Error(kIo) naming
/// the path and the reason (strerror); the temporary file is removed.
KESTREL_API void write_file(const std::filesystem::path& path, const std::string& content);

}  // namespace kestrel
