#include "kestrel/spec.hpp"

#include <charconv>
#include <cmath>

#include "kestrel/error.hpp"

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

Spec& Spec::doc(std::string text) {
  doc_ = std::move(text);
  return *this;
}

PortSpec& Spec::add_port(std::vector<PortSpec>& ports, std::string name, std::string_view type) {
  for (const auto& p : ports) {
    if (p.name == name) throw Error(ErrorCode::kInternal, "port '" + name + "' declared twice");
  }
  ports.push_back(PortSpec{std::move(name), std::string(type), {}, false, false});
  return ports.back();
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
    if (p.name == "max_fps" || p.name == "on_error") {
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
