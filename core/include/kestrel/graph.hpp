// Graph files: parsing, `--set` overrides and validation against the registry.
#pragma once

#include <cstddef>
#include <filesystem>
#include <functional>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include "kestrel/api.hpp"
#include "kestrel/error.hpp"
#include "kestrel/log.hpp"
#include "kestrel/spec.hpp"

namespace kestrel {

class Registry;
struct NodeType;

/// What a full input queue does: `block` back-pressures the producer (no loss); `latest`
/// keeps the newest packets and counts the dropped ones.
enum class Policy { kBlock, kLatest };
/// How an input joins a set: matched by source sequence number, or its most recent value.
enum class Sync { kMatch, kLatest };
/// What a node's exception does: stop the run, or drop that input set and go on.
enum class OnError { kStop, kSkip };

inline constexpr std::size_t kDefaultQueue = 16;

/// One wired input, as the graph file says.
struct InputDecl {
  std::string port;
  std::string from_node, from_port;
  std::size_t queue = kDefaultQueue;
  Policy policy = Policy::kBlock;
  std::optional<Sync> sync;  ///< unset: the port's declared default
  bool back_edge = false;
  std::string json_path;  ///< "/nodes/2/inputs/image"
};

/// One node of the graph file.
struct NodeDecl {
  std::string id, type;
  nlohmann::json params = nlohmann::json::object();
  std::vector<InputDecl> inputs;
  std::optional<double> max_fps;      ///< sources: ticks per second at most
  std::optional<OnError> on_error;    ///< unset: the executor's
  std::optional<LogLevel> log_level;  ///< its NodeLog's; unset: the runner's level
  std::string json_path;              ///< "/nodes/2"
  std::set<std::string> overridden;   ///< params and node keys set by --set, for messages
};

struct ExecutorDecl {
  std::string kind = "sequential";  ///< "sequential", "pipelined" or "pool"
  double max_fps = 0;               ///< 0: unpaced
  OnError on_error = OnError::kStop;
  /// pipelined and pool: how long an idle worker spins before it sleeps
  double spin_us = 20;
  /// pipelined: how long before a paced packet is due its worker wakes to meet it spinning
  /// (0: off); only where the paced workers are no more than the cores.
  double anticipate_us = 50;
  /// pool: how many workers; 0: the cores this process may use (sched_getaffinity), which
  /// are the cpus listed where `cpus` is set.
  unsigned threads = 0;
  /// The cores every thread of the process runs on during the run (as taskset -c lists them,
  /// one number each); empty: wherever the process may.
  std::vector<int> cpus;
};

/// How deep objects and arrays may nest in a graph file (and a `--set` value): deeper is an
/// error, so that nothing that walks a parsed value recursively can overflow the stack.
inline constexpr std::size_t kMaxNesting = 256;

/// Byte offsets of every value of a JSON text, by JSON pointer, to put line numbers on errors.
/// The scan is iterative and accepts any text; it also finds the keys an object repeats and
/// where nesting first goes deeper than kMaxNesting (it records nothing below that level).
class KESTREL_API SourceMap {
 public:
  /// A key given twice in one object: the byte offsets of both.
  struct Duplicate {
    std::string pointer;  ///< of the member, "/nodes/0/params/low"
    std::string key;      ///< as the parser reads it (escapes decoded)
    std::size_t first, second;
  };

  SourceMap() = default;
  explicit SourceMap(const std::string& text);
  /// "file:line:col" of the value at `pointer`, or of its nearest located parent.
  std::string where(const std::string& file, const std::string& pointer) const;
  /// "file:line:col" of byte `offset`.
  std::string at_offset(const std::string& file, std::size_t offset) const;
  /// 1-based line and column of byte `offset`.
  std::pair<int, int> line_col(std::size_t offset) const;
  /// Keys repeated within one object, in text order.
  const std::vector<Duplicate>& duplicates() const { return duplicates_; }
  /// Offset of the `{` or `[` that opens the first level deeper than kMaxNesting.
  std::optional<std::size_t> too_deep() const { return too_deep_; }

 private:
  std::map<std::string, std::size_t> offsets_;
  std::vector<std::size_t> line_starts_;
  std::vector<Duplicate> duplicates_;
  std::optional<std::size_t> too_deep_;
};

/// A parsed graph file.
struct KESTREL_API GraphDecl {
  std::string file;                ///< as given, for messages
  std::filesystem::path base_dir;  ///< relative path params resolve against it
  std::string name;
  ExecutorDecl executor;
  std::vector<NodeDecl> nodes;
  SourceMap source;

  /// "file:line:col: /json/path: " for messages about the value at `pointer`.
  std::string at(const std::string& pointer) const;
  const NodeDecl* find(const std::string& id) const;
};

/// Every problem found in a graph, one message per line; thrown by parse and validate.
class KESTREL_API GraphError : public Error {
 public:
  explicit GraphError(std::vector<std::string> problems);
  ~GraphError() override;
  const std::vector<std::string>& problems() const { return problems_; }

 private:
  std::vector<std::string> problems_;
};

/// Reads and parses a graph file (shape only: field types and names).
KESTREL_API GraphDecl parse_graph_file(const std::filesystem::path& file);
/// Parses graph text; `file` names it in messages, `base_dir` resolves relative paths.
KESTREL_API GraphDecl parse_graph_text(const std::string& text, const std::string& file,
                                       const std::filesystem::path& base_dir);

/// Applies `node.param=value` overrides; the value is read as JSON, else as a string.
KESTREL_API void apply_sets(GraphDecl& graph, const std::vector<std::string>& sets);

/// Checks the graph against the registry: node types, ports, port types, params (type,
/// range, choices, required, the files and folders that input path params name), wiring,
/// required inputs, sync, cycles without a back edge; then makes and configures every node
/// whose params passed, so that a node's own checks in configure fail here too (at the
/// node's /params), and drops it. Fills in param defaults and resolves path params. Throws
/// GraphError listing every problem.
KESTREL_API void validate(GraphDecl& graph, const Registry& registry);

/// Makes and configures node `index` of the graph being validated (its params filled in);
/// what it throws is reported as that node's problem.
using ConfigureFn = std::function<void(std::size_t index, const NodeType& type)>;
/// validate() with `configure` in place of make-configure-drop: Pipeline keeps the nodes it
/// configures. Called in file order, for nodes whose declared checks passed.
KESTREL_API void validate(GraphDecl& graph, const Registry& registry, const ConfigureFn& configure);

/// Checks `given` params against `spec` (names, types, ranges, choices), fills in defaults
/// and resolves relative path params against `base_dir`. Throws GraphError naming the node.
KESTREL_API nlohmann::json resolve_params(const Spec& spec, const nlohmann::json& given,
                                          const std::string& node_id,
                                          const std::filesystem::path& base_dir);

/// Empty when `params` (checked, defaults filled in) keep `rule`, else why not:
/// "breaks rule 'low <= high': low is 200, high is 90".
KESTREL_API std::string rule_problem(const RuleSpec& rule, const nlohmann::json& params);

/// The ids of `graph`'s nodes in an order where each comes after its forward inputs.
KESTREL_API std::vector<std::size_t> topological_order(const GraphDecl& graph);

/// The closest of `candidates` to `name`, or "" when none is close.
KESTREL_API std::string nearest(const std::string& name,
                                const std::vector<std::string>& candidates);

/// The JSON Schema for graph files, with one branch per node type of `registry`.
KESTREL_API nlohmann::json graph_schema(const Registry& registry);

/// Graphviz DOT of a validated graph, port names on the edges.
KESTREL_API std::string to_dot(const GraphDecl& graph, const Registry& registry);

/// The contract of every node type as JSON (what `kestrel plugins --json` prints).
KESTREL_API nlohmann::json describe_plugins(const Registry& registry);

}  // namespace kestrel
