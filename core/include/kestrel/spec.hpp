// A node's contract: its doc, ports and params, declared once in code.
#pragma once

#include <filesystem>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "kestrel/api.hpp"
#include "kestrel/packet.hpp"

namespace kestrel {

/// The value types a param can have.
enum class ParamType {
  kBool,        ///< bool
  kInt,         ///< int, std::int64_t
  kDouble,      ///< double
  kString,      ///< std::string
  kPath,        ///< std::filesystem::path, resolved against the graph file's folder
  kNumberList,  ///< std::vector<double>
  kJson,        ///< nlohmann::json, any value
};

/// Returns the name of `t` as graph files and the schema spell it ("integer", "path", ...).
KESTREL_API const char* to_string(ParamType t);

/// What a path param names. Inputs the node reads are checked at validate time (after
/// resolving against the graph file's folder), so a missing file fails before anything runs;
/// outputs the node writes stay kAny.
enum class PathKind {
  kAny,   ///< no check: an output, or a path used otherwise
  kFile,  ///< an existing regular file (or a link to one)
  kDir,   ///< an existing folder
};

template <class T>
struct ParamTypeOf;
template <>
struct ParamTypeOf<bool> {
  static constexpr ParamType value = ParamType::kBool;
};
template <>
struct ParamTypeOf<int> {
  static constexpr ParamType value = ParamType::kInt;
};
template <>
struct ParamTypeOf<std::int64_t> {
  static constexpr ParamType value = ParamType::kInt;
};
template <>
struct ParamTypeOf<double> {
  static constexpr ParamType value = ParamType::kDouble;
};
template <>
struct ParamTypeOf<std::string> {
  static constexpr ParamType value = ParamType::kString;
};
template <>
struct ParamTypeOf<std::filesystem::path> {
  static constexpr ParamType value = ParamType::kPath;
};
template <>
struct ParamTypeOf<std::vector<double>> {
  static constexpr ParamType value = ParamType::kNumberList;
};
template <>
struct ParamTypeOf<nlohmann::json> {
  static constexpr ParamType value = ParamType::kJson;
};

/// One declared param. Builder methods return *this so they chain.
struct KESTREL_API ParamSpec {
  std::string name;
  ParamType type = ParamType::kInt;
  nlohmann::json default_value;
  std::string doc;
  std::optional<double> min, max;       ///< inclusive range, for numbers
  std::vector<nlohmann::json> allowed;  ///< the only values accepted, when not empty
  bool is_required = false;             ///< no default: the graph must set it
  PathKind path_kind = PathKind::kAny;  ///< path params: what must exist at validate time

  /// Accept only values in [lo, hi] (numbers; for number lists, every element).
  ParamSpec& range(double lo, double hi);
  /// Accept only these values.
  ParamSpec& choices(std::vector<nlohmann::json> values);
  /// The graph must set this param (an empty path counts as unset): the declared default is
  /// never used, the schema lists it as required and validate names it when absent.
  ParamSpec& required();
  /// Path params the node reads: validate checks that the resolved path is an existing
  /// file (existing_file) or folder (existing_dir). An empty value is not checked.
  ParamSpec& existing_file();
  ParamSpec& existing_dir();

  /// Empty when `value` is acceptable, else what was expected ("an integer in [0, 255]").
  std::string check(const nlohmann::json& value) const;
  /// "an integer in [0, 255]", "one of \"circle\", \"line\"", ...
  std::string expectation() const;
};

/// One declared port.
struct KESTREL_API PortSpec {
  std::string name;
  std::string type;  ///< registered payload type name
  std::string doc_text;
  bool is_optional = false;  ///< an input that may be left unwired
  bool sync_latest = false;  ///< an input that takes the newest value instead of matching

  /// This input may be left unwired.
  PortSpec& optional();
  /// This input takes its most recent value ("sync": "latest") unless the graph says otherwise.
  PortSpec& latest();
  PortSpec& doc(std::string text);
};

/// What a node declares in its static `describe(Spec&)`. The validator, `kestrel plugins`
/// and the JSON Schema all read it.
class KESTREL_API Spec {
 public:
  Spec& doc(std::string text);
  /// process() changes no state of the node (members, files, devices), so the pool executor
  /// may run two calls of it at once, each with its own Context: a reentrant node keeps its
  /// work buffers in Context::scratch, not in members. Off by default: the calls of a node
  /// that does not declare it never overlap.
  Spec& reentrant(bool on = true) {
    reentrant_ = on;
    return *this;
  }

  template <class T>
  PortSpec& input(std::string name) {
    return add_port(inputs_, std::move(name), type_name<T>());
  }
  /// An input that accepts any payload type (a logger, a recorder): read it with
  /// Context::packet(), whose `type` names what arrived.
  PortSpec& input_any(std::string name) { return add_port(inputs_, std::move(name), kAnyType); }
  template <class T>
  PortSpec& output(std::string name) {
    return add_port(outputs_, std::move(name), type_name<T>());
  }
  /// Declares a typed param with its default and doc.
  template <class T>
  ParamSpec& param(std::string name, T default_value, std::string doc) {
    nlohmann::json v;
    if constexpr (std::is_same_v<T, std::filesystem::path>) {
      v = default_value.string();
    } else {
      v = default_value;
    }
    return add_param(std::move(name), ParamTypeOf<T>::value, std::move(v), std::move(doc));
  }
  /// String literals declare a string param (or a path param with param<std::filesystem::path>).
  ParamSpec& param(std::string name, const char* default_value, std::string doc) {
    return add_param(std::move(name), ParamType::kString, default_value, std::move(doc));
  }

  const std::string& doc_text() const { return doc_; }
  /// Whether the node declared reentrant().
  bool is_reentrant() const { return reentrant_; }
  const std::vector<PortSpec>& inputs() const { return inputs_; }
  const std::vector<PortSpec>& outputs() const { return outputs_; }
  const std::vector<ParamSpec>& params() const { return params_; }
  const PortSpec* find_input(std::string_view name) const;
  const PortSpec* find_output(std::string_view name) const;
  const ParamSpec* find_param(std::string_view name) const;

  /// Checks the declarations against themselves once describe() is done: every default
  /// (of a param that is not required) within its own type, range and choices, path kinds
  /// only on path params, no param named like a node key (max_fps, on_error). Throws
  /// Error(kInternal) naming the param; the registry refuses the node type with it.
  void check_declarations() const;

 private:
  PortSpec& add_port(std::vector<PortSpec>& ports, std::string name, std::string_view type);
  ParamSpec& add_param(std::string name, ParamType type, nlohmann::json value, std::string doc);

  std::string doc_;
  std::vector<PortSpec> inputs_, outputs_;
  std::vector<ParamSpec> params_;
  bool reentrant_ = false;
};

}  // namespace kestrel
