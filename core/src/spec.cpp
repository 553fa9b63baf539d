#include "kestrel/spec.hpp"

#include <cmath>
#include <sstream>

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

std::string format_number(double v) {
  if (std::floor(v) == v && std::fabs(v) < 1e15) return std::to_string(static_cast<long long>(v));
  std::ostringstream os;
  os << v;
  return os.str();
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
      s = "a path string";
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
  params_.push_back(ParamSpec{std::move(name), type, std::move(value), std::move(doc), {}, {}, {}});
  return params_.back();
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
