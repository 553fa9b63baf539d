// The graph JSON Schema, `kestrel plugins --json` and the DOT drawing, all read from the
// node contracts in the registry.
#include <cmath>
#include <cstdint>
#include <sstream>

#include "cpu_pin.hpp"
#include "kestrel/graph.hpp"
#include "kestrel/registry.hpp"

using nlohmann::json;

namespace kestrel {

namespace {

// A bound as JSON: an integer param's bounds are integers (255, not 255.0).
json bound(const ParamSpec& p, double v) {
  if (p.type == ParamType::kInt && std::fabs(v) < 9.2e18) return static_cast<std::int64_t>(v);
  return v;
}

json param_schema(const ParamSpec& p) {
  json s;
  json bounds = json::object();  // empty where unbounded: update() refuses a null
  if (p.min) bounds["minimum"] = bound(p, *p.min);
  if (p.max) bounds["maximum"] = bound(p, *p.max);
  switch (p.type) {
    case ParamType::kBool:
      s["type"] = "boolean";
      break;
    case ParamType::kInt:
      s["type"] = "integer";
      s.update(bounds);
      break;
    case ParamType::kDouble:
      s["type"] = "number";
      s.update(bounds);
      break;
    case ParamType::kString:
      s["type"] = "string";
      break;
    case ParamType::kPath:
      s["type"] = "string";
      break;
    case ParamType::kNumberList:
      s["type"] = "array";
      s["items"] = json{{"type", "number"}};
      s["items"].update(bounds);
      break;
    case ParamType::kJson:
      break;
  }
  if (!p.allowed.empty()) s["enum"] = p.allowed;
  if (!p.is_required) s["default"] = p.default_value;
  s["description"] = p.doc + (p.is_live ? " (live: may change while the graph runs)" : "");
  // An empty path is "unset", never a value the graph may give a required param.
  if (p.is_required && p.type == ParamType::kPath) s["minLength"] = 1;
  return s;
}

json port_json(const PortSpec& p, bool input) {
  json j{{"name", p.name}, {"type", p.type}, {"doc", p.doc_text}};
  if (input) {
    j["optional"] = p.is_optional;
    j["sync"] = p.sync_latest ? "latest" : "match";
  }
  // Caps as declared; "from params" where a function works them out at validate time.
  if (p.encodings_fn)
    j["encodings"] = "from params";
  else if (!p.encoding_list.empty())
    j["encodings"] = p.encoding_list;
  if (!p.follows_input.empty()) j["follows"] = p.follows_input;
  if (!p.follows_input.empty() && !p.keeps_size) j["resized"] = true;
  if (p.size_fn)
    j["size"] = "from params";
  else if (p.fixed_size.first > 0)
    j["size"] = {p.fixed_size.first, p.fixed_size.second};
  if (p.length_fn)
    j["length"] = "from params";
  else if (p.fixed_length > 0)
    j["length"] = p.fixed_length;
  return j;
}

std::string rules_text(const Spec& spec) {
  std::string s;
  for (const auto& r : spec.rules()) s += (s.empty() ? "" : "; ") + r.text;
  return s;
}

}  // namespace

json graph_schema(const Registry& registry) {
  json types = json::array();
  json branches = json::array();
  json defs;
  defs["endpoint"] = {{"type", "string"},
                      {"pattern", "^[A-Za-z_][A-Za-z0-9_]*\\.[A-Za-z_][A-Za-z0-9_]*$"},
                      {"description", "an output as \"node.port\""}};
  defs["input"] = {
      {"oneOf",
       json::array(
           {{{"$ref", "#/definitions/endpoint"}},
            {{"type", "object"},
             {"required", {"from"}},
             {"additionalProperties", false},
             {"properties",
              {{"from", {{"$ref", "#/definitions/endpoint"}}},
               {"queue",
                {{"type", "integer"},
                 {"minimum", 1},
                 {"maximum", 1048576},
                 {"description", "queue capacity in packets"}}},
               {"policy",
                {{"enum", {"block", "latest"}},
                 {"description",
                  "block: back-pressure, no loss; latest: keep the newest, count drops"}}},
               {"sync",
                {{"enum", {"match", "latest"}},
                 {"description", "match by sequence number, or take the most recent value"}}},
               {"back_edge", {{"type", "boolean"}, {"description", "closes a loop"}}}}}}})}};
  for (const NodeType* t : registry.types()) {
    types.push_back(t->name);
    json params = {
        {"type", "object"}, {"additionalProperties", false}, {"properties", json::object()}};
    json required_params = json::array();
    for (const auto& p : t->spec.params()) {
      params["properties"][p.name] = param_schema(p);
      if (p.is_required) required_params.push_back(p.name);
    }
    if (!required_params.empty()) params["required"] = required_params;
    // JSON Schema (draft 7) has no comparison between two properties: the rules are said in
    // words, and `kestrel validate` checks them.
    if (!t->spec.rules().empty()) params["description"] = "rules: " + rules_text(t->spec);
    json inputs = {
        {"type", "object"}, {"additionalProperties", false}, {"properties", json::object()}};
    json required = json::array();
    for (const auto& p : t->spec.inputs()) {
      inputs["properties"][p.name] = {{"$ref", "#/definitions/input"}};
      if (!p.is_optional) required.push_back(p.name);
    }
    if (!required.empty()) inputs["required"] = required;
    defs["params." + t->name] = params;
    defs["inputs." + t->name] = inputs;
    json then = {{"properties",
                  {{"params", {{"$ref", "#/definitions/params." + t->name}}},
                   {"inputs", {{"$ref", "#/definitions/inputs." + t->name}}}}}};
    json node_required = json::array();
    if (!required.empty()) node_required.push_back("inputs");
    if (!required_params.empty()) node_required.push_back("params");
    if (!node_required.empty()) then["required"] = node_required;
    branches.push_back(
        {{"if", {{"properties", {{"type", {{"const", t->name}}}}}, {"required", {"type"}}}},
         {"then", then}});
  }
  json node = {
      {"type", "object"},
      {"required", {"id", "type"}},
      {"additionalProperties", false},
      {"properties",
       {{"id", {{"type", "string"}, {"pattern", "^[A-Za-z_][A-Za-z0-9_]*$"}}},
        {"type", {{"enum", types}, {"description", "a node type (see `kestrel plugins`)"}}},
        {"doc", {{"type", "string"}}},
        {"params", {{"type", "object"}}},
        {"inputs", {{"type", "object"}}},
        {"max_fps", {{"type", "number"}, {"exclusiveMinimum", 0}}},
        {"on_error", {{"enum", {"stop", "skip"}}}},
        {"log_level",
         {{"enum", log_level_names()},
          {"description",
           "this node's log level (its lines are prefixed \"node 'ID' (TYPE): \"); "
           "unset: the runner's --log-level"}}}}}};
  if (!branches.empty()) node["allOf"] = branches;
  defs["node"] = node;
  return {{"$schema", "http://json-schema.org/draft-07/schema#"},
          {"title", "Kestrel graph file"},
          {"description", "Generated by `kestrel schema` from the node contracts; do not edit."},
          {"type", "object"},
          {"required", {"nodes"}},
          {"additionalProperties", false},
          {"properties",
           {{"$schema", {{"type", "string"}}},
            {"name", {{"type", "string"}}},
            {"description", {{"type", "string"}}},
            {"executor",
             {{"type", "object"},
              {"additionalProperties", false},
              {"properties",
               {{"kind", {{"enum", {"sequential", "pipelined", "pool"}}}},
                {"max_fps", {{"type", "number"}, {"minimum", 0}}},
                {"on_error", {{"enum", {"stop", "skip"}}}},
                {"spin_us", {{"type", "number"}, {"minimum", 0}}},
                {"anticipate_us", {{"type", "number"}, {"minimum", 0}}},
                {"threads", {{"type", "integer"}, {"minimum", 1}, {"maximum", 1024}}},
                {"cpus",
                 {{"type", "array"},
                  {"minItems", 1},
                  {"uniqueItems", true},
                  {"items", {{"type", "integer"}, {"minimum", 0}, {"maximum", detail::kMaxCpu}}},
                  {"description",
                   "the cores every thread of the process runs on during the run, as "
                   "taskset -c numbers them"}}}}}}},
            {"nodes",
             {{"type", "array"}, {"minItems", 1}, {"items", {{"$ref", "#/definitions/node"}}}}}}},
          {"definitions", defs}};
}

json describe_plugins(const Registry& registry) {
  json out = json::array();
  for (const NodeType* t : registry.types()) {
    json j{{"name", t->name},          {"doc", t->spec.doc_text()},
           {"plugin", t->plugin},      {"plugin_version", t->plugin_version},
           {"file", t->file.string()}, {"inputs", json::array()},
           {"outputs", json::array()}, {"params", json::array()}};
    j["reentrant"] = t->spec.is_reentrant();
    for (const auto& p : t->spec.inputs()) j["inputs"].push_back(port_json(p, true));
    for (const auto& p : t->spec.outputs()) j["outputs"].push_back(port_json(p, false));
    for (const auto& p : t->spec.params()) {
      json pj{{"name", p.name}, {"type", to_string(p.type)}, {"doc", p.doc}};
      if (p.is_required)
        pj["required"] = true;
      else
        pj["default"] = p.default_value;
      if (p.path_kind != PathKind::kAny)
        pj["exists"] = p.path_kind == PathKind::kFile ? "file" : "folder";
      if (p.min) pj["min"] = bound(p, *p.min);
      if (p.max) pj["max"] = bound(p, *p.max);
      if (!p.allowed.empty()) pj["choices"] = p.allowed;
      if (p.is_live) pj["live"] = true;
      j["params"].push_back(pj);
    }
    j["rules"] = json::array();
    for (const auto& r : t->spec.rules()) j["rules"].push_back(r.text);
    out.push_back(j);
  }
  return out;
}

std::string to_dot(const GraphDecl& g, const Registry& registry) {
  auto quote = [](const std::string& s) {
    std::string q = "\"";
    for (char c : s) {
      if (c == '"' || c == '\\') q += '\\';
      q += c;
    }
    return q + "\"";
  };
  std::ostringstream os;
  os << "digraph " << quote(g.name) << " {\n  rankdir=LR;\n  node [shape=box, style=rounded];\n";
  for (const auto& n : g.nodes) {
    os << "  " << quote(n.id) << " [label=" << quote(n.id + "\n" + n.type) << "];\n";
  }
  for (const auto& n : g.nodes) {
    const NodeType* t = registry.find(n.type);
    for (const auto& in : n.inputs) {
      std::string type;
      if (t) {
        if (const PortSpec* p = t->spec.find_input(in.port)) type = " (" + p->type + ")";
      }
      os << "  " << quote(in.from_node) << " -> " << quote(n.id)
         << " [label=" << quote(in.from_port + " -> " + in.port + type);
      if (in.back_edge) os << ", style=dashed, constraint=false";
      os << "];\n";
    }
  }
  os << "}\n";
  return os.str();
}

}  // namespace kestrel
