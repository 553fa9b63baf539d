#include "kestrel/spec.hpp"

#include <charconv>
#include <algorithm>
#include <cctype>
#include <cmath>

#include "kestrel/error.hpp"
#include "kestrel/params.hpp"

namespace kestrel {

const char* to_string(ParamType t) {
  switch (t) {
    case ParamType::kBool:
      return "boolean";
    case ParamType::kInt:
      return "integer";
    case ParamType::kDouble:
      return "number";
    case ParamType::kString:
      return "string";
    case ParamType::kPath:
      return "path";
    case ParamType::kNumberList:
      return "number list";
    case ParamType::kJson:
      return "any JSON value";
  }
  return "unknown";
}

namespace {

// Integral values as integers (an integer param's bound is one), others in the shortest form
// that reads back as the same double.
std::string format_number(double v) {
  if (std::floor(v) == v && std::fabs(v) < 9.2e18) return std::to_string(static_cast<long long>(v));
  char buf[64];
  auto [end, ec] = std::to_chars(buf, buf + sizeof buf, v);
  return ec == std::errc() ? std::string(buf, end) : std::to_string(v);
}

bool in_range(const ParamSpec& p, double v) {
  return (!p.min || v >= *p.min) && (!p.max || v <= *p.max);
}

}  // namespace

ParamSpec& ParamSpec::range(double lo, double hi) {
  min = lo;
  max = hi;
  return *this;
}

ParamSpec& ParamSpec::choices(std::vector<nlohmann::json> values) {
  allowed = std::move(values);
  return *this;
}

ParamSpec& ParamSpec::required() {
  is_required = true;
  return *this;
}

ParamSpec& ParamSpec::existing_file() {
  path_kind = PathKind::kFile;
  return *this;
}

ParamSpec& ParamSpec::existing_dir() {
  path_kind = PathKind::kDir;
  return *this;
}

std::string ParamSpec::expectation() const {
  std::string s;
  switch (type) {
    case ParamType::kBool:
      s = "a boolean";
      break;
    case ParamType::kInt:
      s = "an integer";
      break;
    case ParamType::kDouble:
      s = "a number";
      break;
    case ParamType::kString:
      s = "a string";
      break;
    case ParamType::kPath:
      s = path_kind == PathKind::kFile  ? "a path to an existing file"
          : path_kind == PathKind::kDir ? "a path to an existing folder"
                                        : "a path string";
      break;
    case ParamType::kNumberList:
      s = "an array of numbers";
      break;
    case ParamType::kJson:
      s = "any JSON value";
      break;
  }
  if (min || max) {
    s += (type == ParamType::kNumberList) ? " each in [" : " in [";
    s += (min ? format_number(*min) : "-inf") + ", " + (max ? format_number(*max) : "inf") + "]";
  }
  if (!allowed.empty()) {
    s += ", one of ";
    for (std::size_t i = 0; i < allowed.size(); ++i) s += (i ? ", " : "") + allowed[i].dump();
  }
  return s;
}

std::string ParamSpec::check(const nlohmann::json& v) const {
  bool ok = true;
  switch (type) {
    case ParamType::kBool:
      ok = v.is_boolean();
      break;
    case ParamType::kInt:
      ok = v.is_number_integer() && in_range(*this, v.get<double>());
      break;
    case ParamType::kDouble:
      ok = v.is_number() && in_range(*this, v.get<double>());
      break;
    case ParamType::kString:
    case ParamType::kPath:
      ok = v.is_string();
      break;
    case ParamType::kNumberList:
      ok = v.is_array();
      for (const auto& e : v) ok = ok && e.is_number() && in_range(*this, e.get<double>());
      break;
    case ParamType::kJson:
      break;
  }
  if (ok && !allowed.empty()) {
    ok = false;
    for (const auto& a : allowed) ok = ok || a == v;
  }
  return ok ? std::string() : expectation();
}

ParamSpec& ParamSpec::live() {
  is_live = true;
  return *this;
}

PortSpec& PortSpec::optional() {
  is_optional = true;
  return *this;
}

PortSpec& PortSpec::latest() {
  sync_latest = true;
  return *this;
}

PortSpec& PortSpec::doc(std::string text) {
  doc_text = std::move(text);
  return *this;
}

PortSpec& PortSpec::encodings(std::vector<std::string> list) {
  encoding_list = std::move(list);
  return *this;
}

PortSpec& PortSpec::encodings_from(EncodingsFn fn) {
  encodings_fn = std::move(fn);
  return *this;
}

PortSpec& PortSpec::follows(std::string input) {
  follows_input = std::move(input);
  return *this;
}

PortSpec& PortSpec::resized() {
  keeps_size = false;
  return *this;
}

PortSpec& PortSpec::size(int width, int height) {
  fixed_size = {width, height};
  return *this;
}

PortSpec& PortSpec::size_from(SizeFn fn) {
  size_fn = std::move(fn);
  return *this;
}

PortSpec& PortSpec::length(int values) {
  fixed_length = values;
  return *this;
}

PortSpec& PortSpec::length_from(LengthFn fn) {
  length_fn = std::move(fn);
  return *this;
}

bool PortSpec::declares_caps() const {
  return !encoding_list.empty() || encodings_fn || fixed_size.first > 0 || size_fn ||
         fixed_length > 0 || length_fn || !follows_input.empty();
}

Caps PortSpec::caps(const Params& params) const {
  Caps c;
  c.encodings = encodings_fn ? encodings_fn(params) : encoding_list;
  auto [w, h] = size_fn ? size_fn(params) : fixed_size;
  if (w > 0 && h > 0) {
    c.width = w;
    c.height = h;
  }
  c.length = std::max(0, length_fn ? length_fn(params) : fixed_length);
  return c;
}

namespace {

// One side of a comparison rule: a param's value or a number.
struct Operand {
  std::string param;  // empty: a number
  double number = 0;
  double value(const Params& p) const { return param.empty() ? number : p.at(param).get<double>(); }
};

std::string trim(std::string_view s) {
  std::size_t b = s.find_first_not_of(" \t"), e = s.find_last_not_of(" \t");
  return b == std::string_view::npos ? std::string() : std::string(s.substr(b, e - b + 1));
}

Operand parse_operand(const std::string& text, const std::string& rule) {
  Operand o;
  if (text.empty()) throw Error(ErrorCode::kInternal, "rule '" + rule + "': an operand is missing");
  const char* end = text.data() + text.size();
  auto [ptr, ec] = std::from_chars(text.data(), end, o.number);
  if (ec == std::errc() && ptr == end) return o;
  for (char c : text) {
    if (!(std::isalnum(static_cast<unsigned char>(c)) || c == '_')) {
      throw Error(ErrorCode::kInternal, "rule '" + rule + "': '" + text +
                                            "' is neither a param name nor a number");
    }
  }
  o.param = text;
  return o;
}

}  // namespace

Spec& Spec::rule(std::string comparison) {
  static constexpr const char* kOps[] = {"<=", ">=", "==", "!=", "<", ">"};
  std::size_t at = std::string::npos;
  std::string op;
  for (const char* candidate : kOps) {
    std::size_t i = comparison.find(candidate);
    if (i != std::string::npos && i < at) {
      at = i;
      op = candidate;
    }
  }
  if (at == std::string::npos) {
    throw Error(ErrorCode::kInternal, "rule '" + comparison +
                                          "': expected a comparison of two operands with <, <=, "
                                          ">, >=, == or !=");
  }
  Operand a = parse_operand(trim(std::string_view(comparison).substr(0, at)), comparison);
  Operand b = parse_operand(trim(std::string_view(comparison).substr(at + op.size())), comparison);
  std::vector<std::string> names;
  for (const Operand* o : {&a, &b}) {
    if (!o->param.empty()) names.push_back(o->param);
  }
  if (names.empty())
    throw Error(ErrorCode::kInternal, "rule '" + comparison + "' names no param");
  auto holds = [a, b, op](const Params& p) {
    const double x = a.value(p), y = b.value(p);
    if (op == "<") return x < y;
    if (op == "<=") return x <= y;
    if (op == ">") return x > y;
    if (op == ">=") return x >= y;
    if (op == "==") return x == y;
    return x != y;
  };
  std::string text = trim(std::string_view(comparison).substr(0, at)) + " " + op + " " +
                     trim(std::string_view(comparison).substr(at + op.size()));
  rules_.push_back(RuleSpec{std::move(text), std::move(names), std::move(holds), true});
  return *this;
}

Spec& Spec::rule(std::string text, std::vector<std::string> params,
                 std::function<bool(const Params&)> holds) {
  if (!holds) throw Error(ErrorCode::kInternal, "rule '" + text + "' has no predicate");
  rules_.push_back(RuleSpec{std::move(text), std::move(params), std::move(holds), false});
  return *this;
}

Spec& Spec::doc(std::string text) {
  doc_ = std::move(text);
  return *this;
}

PortSpec& Spec::add_port(std::vector<PortSpec>& ports, std::string name, std::string_view type) {
  for (const auto& p : ports) {
    if (p.name == name) throw Error(ErrorCode::kInternal, "port '" + name + "' declared twice");
  }
  PortSpec& p = ports.emplace_back();
  p.name = std::move(name);
  p.type = std::string(type);
  return p;
}

ParamSpec& Spec::add_param(std::string name, ParamType type, nlohmann::json value,
                           std::string doc) {
  if (find_param(name)) throw Error(ErrorCode::kInternal, "param '" + name + "' declared twice");
  ParamSpec& p = params_.emplace_back();
  p.name = std::move(name);
  p.type = type;
  p.default_value = std::move(value);
  p.doc = std::move(doc);
  return p;
}

void Spec::check_declarations() const {
  for (const auto& p : params_) {
    auto fail = [&](const std::string& why) {
      throw Error(ErrorCode::kInternal, "param '" + p.name + "': " + why);
    };
    if (p.name == "max_fps" || p.name == "on_error" || p.name == "log_level") {
      fail("the name is the node key of the same name (--set NODE." + p.name +
           " sets that); choose another");
    }
    if (p.path_kind != PathKind::kAny && p.type != ParamType::kPath)
      fail("existing_file() and existing_dir() apply to path params only");
    if (p.min && p.max && *p.min > *p.max)
      fail("range [" + format_number(*p.min) + ", " + format_number(*p.max) + "] is empty");
    if (p.is_required) continue;  // its default is never used
    if (std::string want = p.check(p.default_value); !want.empty()) {
      fail("the default " +
           p.default_value.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace) +
           " is not " + want);
    }
  }
  for (const auto& r : rules_) {
    for (const auto& name : r.params) {
      const ParamSpec* p = find_param(name);
      if (!p) throw Error(ErrorCode::kInternal, "rule '" + r.text + "': no param '" + name + "'");
      if (r.compares_numbers && p->type != ParamType::kInt && p->type != ParamType::kDouble) {
        throw Error(ErrorCode::kInternal, "rule '" + r.text + "': param '" + name + "' is " +
                                              to_string(p->type) + ", not a number");
      }
    }
  }
  for (const auto& o : outputs_) {
    if (!o.follows_input.empty() && !find_input(o.follows_input)) {
      throw Error(ErrorCode::kInternal, "output '" + o.name + "' follows input '" +
                                            o.follows_input + "', which is not declared");
    }
  }
}

namespace {
template <class T>
const T* find_named(const std::vector<T>& v, std::string_view name) {
  for (const auto& x : v) {
    if (x.name == name) return &x;
  }
  return nullptr;
}
}  // namespace

const PortSpec* Spec::find_input(std::string_view name) const { return find_named(inputs_, name); }
const PortSpec* Spec::find_output(std::string_view name) const {
  return find_named(outputs_, name);
}
const ParamSpec* Spec::find_param(std::string_view name) const { return find_named(params_, name); }

}  // namespace kestrel
