// A node's contract: its doc, ports and params, declared once in code.
#pragma once

#include <filesystem>
#include <functional>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "kestrel/api.hpp"
#include "kestrel/packet.hpp"

namespace kestrel {

class Params;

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
  bool is_live = false;                 ///< may change while the graph runs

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
  /// The param may change while the graph runs (`kestrel run --control`, Pipeline::set_param):
  /// the change is checked as the graph file's value would be (type, range, choices, rules,
  /// the node's own configure) and applied between two calls of the node, never during one,
  /// by calling configure again with every param, the changed one new. Declare it only where
  /// configure just reads params: what it opens or allocates it would do again.
  ParamSpec& live();

  /// Empty when `value` is acceptable, else what was expected ("an integer in [0, 255]").
  std::string check(const nlohmann::json& value) const;
  /// "an integer in [0, 255]", "one of \"circle\", \"line\"", ...
  std::string expectation() const;
};

/// What is known before the first frame about the payloads on a port: the image encodings
/// it may carry, a fixed image size, the length of its feature vectors. The validator works
/// them out along the graph (GStreamer's caps negotiation, done statically), so a bgr8 camera
/// wired into a mono8 node two nodes downstream fails `kestrel validate`. An empty or zero
/// field is not known: anything goes there.
struct KESTREL_API Caps {
  std::vector<std::string> encodings;  ///< Image: the encodings it may carry; empty: any
  int width = 0, height = 0;           ///< Image: its size; 0: not fixed
  int length = 0;                      ///< feature vectors: values in each; 0: not fixed
};

/// Param-derived caps, called at validate time with the node's checked params (defaults
/// filled in, paths resolved). An empty list or a zero means "not known". They may read
/// files the params name (a model's feature length); what they throw is reported as the
/// node's problem at its /params.
using EncodingsFn = std::function<std::vector<std::string>(const Params&)>;
using SizeFn = std::function<std::pair<int, int>(const Params&)>;
using LengthFn = std::function<int(const Params&)>;

/// One declared port.
struct KESTREL_API PortSpec {
  std::string name;
  std::string type;  ///< registered payload type name
  std::string doc_text;
  bool is_optional = false;  ///< an input that may be left unwired
  bool sync_latest = false;  ///< an input that takes the newest value instead of matching
  /// Caps, as declared. On an input: what it accepts; on an output: what it produces, after
  /// what it follows (see follows()).
  std::vector<std::string> encoding_list;
  EncodingsFn encodings_fn;
  std::pair<int, int> fixed_size{0, 0};
  SizeFn size_fn;
  int fixed_length = 0;
  LengthFn length_fn;
  std::string follows_input;  ///< outputs: the input whose caps this output passes on
  bool keeps_size = true;     ///< with follows: the input's size passes on too (see resized())

  /// This input may be left unwired.
  PortSpec& optional();
  /// This input takes its most recent value ("sync": "latest") unless the graph says otherwise.
  PortSpec& latest();
  PortSpec& doc(std::string text);

  /// Input: the image encodings it accepts. Output: those it produces (one, or those it may).
  /// @code
  /// s.input<kestrel::Image>("image").encodings({"mono8"});
  /// @endcode
  PortSpec& encodings(std::vector<std::string> list);
  /// The same, worked out from params (a camera's `encoding` param, say).
  PortSpec& encodings_from(EncodingsFn fn);
  /// Output: its caps are those arriving at input `input` (encodings, size, length), except
  /// what this port declares itself. A node whose output follows its input says so, and the
  /// validator's check reaches through it.
  /// @code
  /// s.output<kestrel::Image>("image").follows("image");                        // crop: size from params below
  /// s.output<kestrel::Image>("mask").follows("image").encodings({"mono8"});    // same size, mono8
  /// @endcode
  PortSpec& follows(std::string input);
  /// Output with follows(): its size is not its input's (regions cut out, a resize, tiles):
  /// the encoding and length pass on, the size does not (unknown unless size() says it).
  PortSpec& resized();
  /// A fixed image size: what an input requires, or what an output produces.
  PortSpec& size(int width, int height);
  PortSpec& size_from(SizeFn fn);
  /// A fixed feature-vector length: what an input requires, or what an output produces.
  PortSpec& length(int values);
  PortSpec& length_from(LengthFn fn);

  /// Whether any caps are declared (follows included).
  bool declares_caps() const;
  /// The caps this port declares for `params` (the declared lists and numbers, then the
  /// functions), follows() not applied. Throws what a function throws.
  Caps caps(const Params& params) const;
};

/// A rule between params, checked at validate time and before a live change, after each
/// param's own type and range: `low <= high`.
struct KESTREL_API RuleSpec {
  std::string text;                  ///< "low <= high", or the predicate's description
  std::vector<std::string> params;   ///< the params it reads, for messages and JSON paths
  std::function<bool(const Params&)> holds;
  bool compares_numbers = false;  ///< a comparison: every param it names is a number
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
  /// A rule between params, a comparison of two operands, each a number param or a number:
  /// `<`, `<=`, `>`, `>=`, `==` or `!=`. The validator (and a live change) refuses params
  /// that break it, naming the rule and the values; the schema documents it. A text that is
  /// not such a comparison fails at describe time (the registry refuses the node type).
  /// @code
  /// s.rule("low <= high");
  /// @endcode
  Spec& rule(std::string comparison);
  /// A rule no comparison can say: `holds` is true when the params are acceptable; `text`
  /// says what it wants ("one of list and folder is set"), `params` which params it reads.
  Spec& rule(std::string text, std::vector<std::string> params,
             std::function<bool(const Params&)> holds);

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
  const std::vector<RuleSpec>& rules() const { return rules_; }
  const PortSpec* find_input(std::string_view name) const;
  const PortSpec* find_output(std::string_view name) const;
  const ParamSpec* find_param(std::string_view name) const;

  /// Checks the declarations against themselves once describe() is done: every default
  /// (of a param that is not required) within its own type, range and choices, path kinds
  /// only on path params, no param named like a node key (max_fps, on_error, log_level),
  /// rules naming declared number params, follows() naming a declared input. Throws
  /// Error(kInternal) naming the param; the registry refuses the node type with it.
  void check_declarations() const;

 private:
  PortSpec& add_port(std::vector<PortSpec>& ports, std::string name, std::string_view type);
  ParamSpec& add_param(std::string name, ParamType type, nlohmann::json value, std::string doc);

  std::string doc_;
  std::vector<PortSpec> inputs_, outputs_;
  std::vector<ParamSpec> params_;
  std::vector<RuleSpec> rules_;
  bool reentrant_ = false;
};

}  // namespace kestrel
