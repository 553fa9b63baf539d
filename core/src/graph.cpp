// Graph files: parse the shape, apply --set, validate against the registry.
#include "kestrel/graph.hpp"

#include <algorithm>
#include <fstream>
#include <regex>
#include <set>
#include <sstream>

#include "cpu_pin.hpp"
#include "kestrel/params.hpp"
#include "kestrel/registry.hpp"

namespace fs = std::filesystem;
using nlohmann::json;

namespace kestrel {

GraphError::GraphError(std::vector<std::string> problems)
    : Error(ErrorCode::kGraph,
            [&] {
              std::string s;
              for (std::size_t i = 0; i < problems.size(); ++i) s += (i ? "\n" : "") + problems[i];
              return s;
            }()),
      problems_(std::move(problems)) {}

GraphError::~GraphError() = default;

std::string GraphDecl::at(const std::string& pointer) const {
  return source.where(file, pointer) + ": " + (pointer.empty() ? "/" : pointer) + ": ";
}

const NodeDecl* GraphDecl::find(const std::string& id) const {
  for (const auto& n : nodes) {
    if (n.id == id) return &n;
  }
  return nullptr;
}

namespace {

std::size_t edit_distance(const std::string& a, const std::string& b) {
  std::vector<std::size_t> prev(b.size() + 1), cur(b.size() + 1);
  for (std::size_t j = 0; j <= b.size(); ++j) prev[j] = j;
  for (std::size_t i = 1; i <= a.size(); ++i) {
    cur[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      std::size_t sub = prev[j - 1] + (a[i - 1] == b[j - 1] ? 0 : 1);
      cur[j] = std::min({prev[j] + 1, cur[j - 1] + 1, sub});
    }
    std::swap(prev, cur);
  }
  return prev[b.size()];
}

std::string did_you_mean(const std::string& name, const std::vector<std::string>& candidates) {
  std::string n = nearest(name, candidates);
  return n.empty() ? std::string() : " (did you mean '" + n + "'?)";
}

std::string list_names(const std::vector<std::string>& names) {
  if (names.empty()) return "none";
  std::string s;
  for (std::size_t i = 0; i < names.size(); ++i) s += (i ? ", " : "") + names[i];
  return s;
}

// A value as it would appear in the file, for messages; bytes that are not UTF-8 (a
// corrupt file) are shown as U+FFFD rather than thrown over.
std::string show(const json& v) { return v.dump(-1, ' ', false, json::error_handler_t::replace); }

const char* json_kind(const json& v) {
  switch (v.type()) {
    case json::value_t::null:
      return "null";
    case json::value_t::boolean:
      return "a boolean";
    case json::value_t::number_integer:
    case json::value_t::number_unsigned:
    case json::value_t::number_float:
      return "a number";
    case json::value_t::string:
      return "a string";
    case json::value_t::array:
      return "an array";
    case json::value_t::object:
      return "an object";
    default:
      return "a value";
  }
}

// Collects the problems of one graph, each prefixed with file:line:col and the JSON path.
struct Problems {
  const GraphDecl& g;
  std::vector<std::string> list;
  void add(const std::string& pointer, const std::string& msg) {
    list.push_back(g.at(pointer) + msg);
  }
  void unknown_keys(const json& obj, const std::string& pointer,
                    const std::vector<std::string>& known, const char* what) {
    for (const auto& [k, v] : obj.items()) {
      if (std::find(known.begin(), known.end(), k) == known.end()) {
        add(pointer + "/" + k, std::string("unknown ") + what + " key '" + k + "'" +
                                   did_you_mean(k, known) + "; known: " + list_names(known));
      }
    }
  }
};

// What a value of the wrong kind was expected to be, or "" once `out` is set. Graph files and
// --set share these, so both say the same.
std::string on_error_from(const json& v, OnError& out) {
  if (v == "stop" || v == "skip") {
    out = v == "stop" ? OnError::kStop : OnError::kSkip;
    return "";
  }
  return "expected \"stop\" or \"skip\", got " + show(v);
}

std::string number_from(const json& v, bool allow_zero, double& out) {
  if (v.is_number() && (v.get<double>() > 0 || (allow_zero && v.get<double>() == 0))) {
    out = v.get<double>();
    return "";
  }
  return std::string("expected a number ") + (allow_zero ? ">= 0" : "> 0") + ", got " + show(v);
}

const std::vector<std::string> kExecutorKeys = {"kind",          "max_fps", "on_error", "spin_us",
                                                "anticipate_us", "threads", "cpus"};
// Node keys that are not params; --set NODE.KEY sets them too.
const std::vector<std::string> kNodeSettableKeys = {"max_fps", "on_error", "log_level"};

// Sets executor key `key` (one of kExecutorKeys) from `v`.
std::string set_executor_key(ExecutorDecl& e, const std::string& key, const json& v) {
  if (key == "kind") {
    if (v == "sequential" || v == "pipelined" || v == "pool") {
      e.kind = v.get<std::string>();
      return "";
    }
    return "expected \"sequential\", \"pipelined\" or \"pool\", got " + show(v);
  }
  if (key == "threads") {
    // 1 to 1024 workers; 0 would run nothing, and a typo of 10000 would exhaust the process.
    if (v.is_number_integer() && v.get<std::int64_t>() >= 1 && v.get<std::int64_t>() <= 1024) {
      e.threads = static_cast<unsigned>(v.get<std::int64_t>());
      return "";
    }
    return "expected an integer from 1 to 1024 (pool workers), got " + show(v);
  }
  if (key == "cpus") {
    // Whether this machine has them is for the run to say (CpuPin): a graph is checked on
    // one machine and flown on another.
    const std::string expected = "expected a list of distinct cpu numbers from 0 to " +
                                 std::to_string(detail::kMaxCpu) +
                                 " (as taskset -c numbers them), got " + show(v);
    if (!v.is_array() || v.empty()) return expected;
    std::vector<int> cpus;
    for (const json& c : v) {
      if (!c.is_number_integer() || c.get<std::int64_t>() < 0 ||
          c.get<std::int64_t>() > detail::kMaxCpu)
        return expected;
      const int cpu = static_cast<int>(c.get<std::int64_t>());
      if (std::find(cpus.begin(), cpus.end(), cpu) != cpus.end()) {
        return "cpu " + std::to_string(cpu) + " is listed twice, in " + show(v);
      }
      cpus.push_back(cpu);
    }
    e.cpus = std::move(cpus);
    return "";
  }
  if (key == "on_error") return on_error_from(v, e.on_error);
  double& field = key == "max_fps" ? e.max_fps : key == "spin_us" ? e.spin_us : e.anticipate_us;
  return number_from(v, true, field);
}

std::string log_level_from(const json& v, std::optional<LogLevel>& out) {
  if (v.is_string()) {
    if (auto level = parse_log_level(v.get<std::string>())) {
      out = level;
      return "";
    }
  }
  std::string accepted;
  for (const auto& name : log_level_names())
    accepted += (accepted.empty() ? "" : ", ") + show(name);
  return "expected a log level, one of " + accepted + ", got " + show(v) +
         (v.is_string() ? did_you_mean(v.get<std::string>(), log_level_names()) : "");
}

// Sets node key `key` (one of kNodeSettableKeys) from `v`.
std::string set_node_key(NodeDecl& n, const std::string& key, const json& v) {
  if (key == "log_level") return log_level_from(v, n.log_level);
  if (key == "on_error") {
    OnError oe{};
    std::string why = on_error_from(v, oe);
    if (why.empty()) n.on_error = oe;
    return why;
  }
  double fps = 0;
  std::string why = number_from(v, false, fps);
  if (why.empty()) n.max_fps = fps;
  return why;
}

void parse_input(const std::string& port, const json& v, const std::string& ptr, NodeDecl& node,
                 Problems& p) {
  InputDecl in;
  in.port = port;
  in.json_path = ptr;
  std::string from;
  if (v.is_string()) {
    from = v.get<std::string>();
  } else if (v.is_object()) {
    p.unknown_keys(v, ptr, {"from", "queue", "policy", "back_edge", "sync"}, "input");
    if (!v.contains("from")) {
      p.add(ptr, "an input object needs \"from\": \"node.port\"");
      return;
    }
    if (!v["from"].is_string()) {
      p.add(ptr + "/from", std::string("expected \"node.port\", got ") + json_kind(v["from"]));
      return;
    }
    from = v["from"].get<std::string>();
    if (v.contains("queue")) {
      const json& q = v["queue"];
      if (q.is_number_integer() && q.get<long long>() >= 1 && q.get<long long>() <= 1 << 20) {
        in.queue = q.get<std::size_t>();
      } else {
        p.add(ptr + "/queue", "expected an integer in [1, 1048576], got " + show(q));
      }
    }
    if (v.contains("policy")) {
      if (v["policy"] == "block")
        in.policy = Policy::kBlock;
      else if (v["policy"] == "latest")
        in.policy = Policy::kLatest;
      else
        p.add(ptr + "/policy", "expected \"block\" or \"latest\", got " + show(v["policy"]));
    }
    if (v.contains("sync")) {
      if (v["sync"] == "match")
        in.sync = Sync::kMatch;
      else if (v["sync"] == "latest")
        in.sync = Sync::kLatest;
      else
        p.add(ptr + "/sync", "expected \"match\" or \"latest\", got " + show(v["sync"]));
    }
    if (v.contains("back_edge")) {
      if (v["back_edge"].is_boolean())
        in.back_edge = v["back_edge"].get<bool>();
      else
        p.add(ptr + "/back_edge", "expected a boolean, got " + show(v["back_edge"]));
      if (in.back_edge && v.contains("policy") && v["policy"] == "block") {
        p.add(ptr + "/policy",
              "a back edge never blocks (it would deadlock the loop); use \"latest\"");
      }
    }
  } else {
    p.add(ptr, std::string("expected \"node.port\" or an input object, got ") + json_kind(v));
    return;
  }
  auto dot = from.find('.');
  if (dot == std::string::npos || dot == 0 || dot + 1 == from.size()) {
    p.add(v.is_object() ? ptr + "/from" : ptr, "expected \"node.port\", got \"" + from + "\"");
    return;
  }
  in.from_node = from.substr(0, dot);
  in.from_port = from.substr(dot + 1);
  if (in.back_edge) {
    in.policy = Policy::kLatest;
    in.sync = Sync::kLatest;
    if (!v.contains("queue")) in.queue = 1;
  }
  node.inputs.push_back(std::move(in));
}

void parse_shape(const json& root, GraphDecl& g, Problems& p) {
  if (!root.is_object()) {
    p.add("", std::string("a graph file holds an object, got ") + json_kind(root));
    return;
  }
  p.unknown_keys(root, "", {"$schema", "name", "description", "executor", "nodes"}, "graph");
  if (root.contains("name")) {
    if (root["name"].is_string())
      g.name = root["name"];
    else
      p.add("/name", std::string("expected a string, got ") + json_kind(root["name"]));
  }
  if (g.name.empty()) g.name = fs::path(g.file).stem().string();
  for (const char* key : {"$schema", "description"}) {
    if (root.contains(key) && !root[key].is_string()) {
      p.add(std::string("/") + key, std::string("expected a string, got ") + json_kind(root[key]));
    }
  }
  if (root.contains("executor")) {
    const json& e = root["executor"];
    if (!e.is_object()) {
      p.add("/executor", std::string("expected an object, got ") + json_kind(e));
    } else {
      p.unknown_keys(e, "/executor", kExecutorKeys, "executor");
      for (const auto& key : kExecutorKeys) {
        if (!e.contains(key)) continue;
        if (std::string why = set_executor_key(g.executor, key, e[key]); !why.empty())
          p.add("/executor/" + key, why);
      }
    }
  }
  if (!root.contains("nodes")) {
    p.add("", "a graph needs \"nodes\": an array of node objects");
    return;
  }
  if (!root["nodes"].is_array()) {
    p.add("/nodes",
          std::string("expected an array of node objects, got ") + json_kind(root["nodes"]));
    return;
  }
  static const std::regex id_re("[A-Za-z_][A-Za-z0-9_]*");
  const json& nodes = root["nodes"];
  for (std::size_t i = 0; i < nodes.size(); ++i) {
    const json& n = nodes[i];
    std::string ptr = "/nodes/" + std::to_string(i);
    if (!n.is_object()) {
      p.add(ptr, std::string("expected a node object, got ") + json_kind(n));
      continue;
    }
    p.unknown_keys(n, ptr,
                   {"id", "type", "params", "inputs", "max_fps", "on_error", "log_level", "doc"},
                   "node");
    NodeDecl d;
    d.json_path = ptr;
    // A member of the wrong kind is reported where it is, not as missing from its node.
    if (!n.contains("id")) {
      p.add(ptr, "a node needs \"id\": a string");
    } else if (!n["id"].is_string()) {
      p.add(ptr + "/id", std::string("expected a string, got ") + json_kind(n["id"]));
    } else {
      d.id = n["id"];
      if (!std::regex_match(d.id, id_re)) {
        p.add(ptr + "/id", "node id '" + d.id + "' must match [A-Za-z_][A-Za-z0-9_]*");
      } else if (d.id == "executor") {
        p.add(ptr + "/id",
              "node id 'executor' is reserved: --set executor.KEY sets the graph's executor; "
              "rename the node");
      }
    }
    if (!n.contains("type")) {
      p.add(ptr, "a node needs \"type\": a node type name (see `kestrel plugins`)");
    } else if (!n["type"].is_string()) {
      p.add(ptr + "/type", std::string("expected a string, got ") + json_kind(n["type"]));
    } else {
      d.type = n["type"];
    }
    if (n.contains("doc") && !n["doc"].is_string())
      p.add(ptr + "/doc", std::string("expected a string, got ") + json_kind(n["doc"]));
    if (n.contains("params")) {
      if (n["params"].is_object())
        d.params = n["params"];
      else
        p.add(ptr + "/params", std::string("expected an object, got ") + json_kind(n["params"]));
    }
    if (n.contains("inputs")) {
      if (!n["inputs"].is_object()) {
        p.add(ptr + "/inputs", std::string("expected an object, got ") + json_kind(n["inputs"]));
      } else {
        for (const auto& [port, v] : n["inputs"].items()) {
          parse_input(port, v, ptr + "/inputs/" + port, d, p);
        }
      }
    }
    for (const auto& key : kNodeSettableKeys) {
      if (!n.contains(key)) continue;
      if (std::string why = set_node_key(d, key, n[key]); !why.empty()) p.add(ptr + "/" + key, why);
    }
    g.nodes.push_back(std::move(d));
  }
}

}  // namespace

std::string nearest(const std::string& name, const std::vector<std::string>& candidates) {
  std::string best;
  std::size_t best_d = std::max<std::size_t>(2, (name.size() + 1) / 2) + 1;
  for (const auto& c : candidates) {
    std::size_t d = edit_distance(name, c);
    if (d < best_d) {
      best_d = d;
      best = c;
    }
  }
  return best;
}

GraphDecl parse_graph_text(const std::string& text, const std::string& file,
                           const fs::path& base_dir) {
  GraphDecl g;
  g.file = file;
  g.base_dir = base_dir;
  // Scanned before parsing: deep nesting is refused before anything recursive sees it.
  g.source = SourceMap(text);
  if (auto deep = g.source.too_deep()) {
    throw GraphError({g.source.at_offset(file, *deep) + ": nesting deeper than " +
                      std::to_string(kMaxNesting) + " levels"});
  }
  json root;
  try {
    root = json::parse(text);
  } catch (const json::parse_error& e) {
    std::string msg = e.what();
    // nlohmann says "[json.exception.parse_error.101] parse error at line L, column C: why".
    auto colon = msg.find(": ", msg.find("column"));
    std::string why = colon == std::string::npos ? msg : msg.substr(colon + 2);
    std::size_t offset = e.byte > 0 ? e.byte - 1 : 0;
    int line = 1, col = 1;
    for (std::size_t i = 0; i < offset && i < text.size(); ++i) {
      if (text[i] == '\n') {
        ++line;
        col = 1;
      } else {
        ++col;
      }
    }
    throw GraphError({file + ":" + std::to_string(line) + ":" + std::to_string(col) +
                      ": malformed JSON: " + why});
  } catch (const json::exception& e) {
    // A number too large for a double ("1e309"): nlohmann names the literal, not where it is.
    std::string msg = e.what();
    std::string where = file;
    auto q = msg.find('\'');
    if (q != std::string::npos) {
      std::string literal = msg.substr(q + 1, msg.rfind('\'') - q - 1);
      if (auto at = text.find(literal); !literal.empty() && at != std::string::npos) {
        where = g.source.at_offset(file, at);
      }
    }
    throw GraphError({where + ": malformed JSON: " + msg.substr(msg.find(']') + 2)});
  }
  Problems p{g, {}};
  // The parser keeps the last of a repeated key; the file's author may have meant the first.
  for (const auto& d : g.source.duplicates()) {
    p.list.push_back(g.source.at_offset(file, d.second) + ": " + d.pointer + ": duplicate key '" +
                     d.key + "' (first at " + g.source.at_offset(file, d.first) +
                     "); an object takes each key once");
  }
  parse_shape(root, g, p);
  if (!p.list.empty()) throw GraphError(std::move(p.list));
  return g;
}

GraphDecl parse_graph_file(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) {
    throw GraphError({file.string() + ": cannot read graph file (" +
                      (fs::exists(file) ? "permission denied" : "no such file") + ")"});
  }
  std::stringstream ss;
  ss << in.rdbuf();
  fs::path base = fs::absolute(file).parent_path();
  return parse_graph_text(ss.str(), file.string(), base);
}

void apply_sets(GraphDecl& g, const std::vector<std::string>& sets) {
  std::vector<std::string> problems;
  std::vector<std::string> ids;
  for (const auto& n : g.nodes) ids.push_back(n.id);
  for (const auto& s : sets) {
    // A value may be long (a whole array): messages quote its start.
    const std::string where = "--set '" + (s.size() > 80 ? s.substr(0, 60) + "..." : s) + "': ";
    auto eq = s.find('=');
    auto dot = s.find('.');
    if (eq == std::string::npos || dot == std::string::npos || dot > eq || dot == 0 ||
        dot + 1 == eq) {
      problems.push_back(where + "expected node.param=value");
      continue;
    }
    std::string id = s.substr(0, dot), param = s.substr(dot + 1, eq - dot - 1);
    std::string text = s.substr(eq + 1);
    if (SourceMap(text).too_deep()) {
      problems.push_back(where + "the value nests deeper than " + std::to_string(kMaxNesting) +
                         " levels");
      continue;
    }
    json value = json::parse(text, nullptr, false);
    if (value.is_discarded()) value = text;  // a bare word is a string
    // No node is called "executor" (parse refuses the id), so this cannot shadow one.
    if (id == "executor") {
      if (std::find(kExecutorKeys.begin(), kExecutorKeys.end(), param) == kExecutorKeys.end()) {
        problems.push_back(where + "no executor key '" + param + "'" +
                           did_you_mean(param, kExecutorKeys) +
                           "; executor keys: " + list_names(kExecutorKeys));
      } else if (std::string why = set_executor_key(g.executor, param, value); !why.empty()) {
        problems.push_back(where + why);
      }
      continue;
    }
    auto it = std::find_if(g.nodes.begin(), g.nodes.end(), [&](auto& n) { return n.id == id; });
    if (it == g.nodes.end()) {
      problems.push_back(where + "no node '" + id + "' in " + g.file + did_you_mean(id, ids));
      continue;
    }
    it->overridden.insert(param);
    // max_fps, on_error and log_level are the node's own keys, never params (Spec refuses
    // those names).
    if (std::find(kNodeSettableKeys.begin(), kNodeSettableKeys.end(), param) !=
        kNodeSettableKeys.end()) {
      if (std::string why = set_node_key(*it, param, value); !why.empty())
        problems.push_back(where + why);
      continue;
    }
    it->params[param] = value;
  }
  if (!problems.empty()) throw GraphError(std::move(problems));
}

std::vector<std::size_t> topological_order(const GraphDecl& g) {
  std::map<std::string, std::size_t> index;
  for (std::size_t i = 0; i < g.nodes.size(); ++i) index[g.nodes[i].id] = i;
  std::vector<std::size_t> indegree(g.nodes.size(), 0);
  std::vector<std::vector<std::size_t>> out(g.nodes.size());
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    for (const auto& in : g.nodes[i].inputs) {
      auto it = index.find(in.from_node);
      if (in.back_edge || it == index.end()) continue;
      out[it->second].push_back(i);
      ++indegree[i];
    }
  }
  std::vector<std::size_t> order;
  std::set<std::size_t> ready;  // smallest file index first: a stable, readable order
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    if (indegree[i] == 0) ready.insert(i);
  }
  while (!ready.empty()) {
    std::size_t n = *ready.begin();
    ready.erase(ready.begin());
    order.push_back(n);
    for (std::size_t m : out[n]) {
      if (--indegree[m] == 0) ready.insert(m);
    }
  }
  return order;  // shorter than nodes when there is a cycle
}

std::string rule_problem(const RuleSpec& rule, const json& params) {
  std::string why;
  try {
    if (rule.holds(Params("", params))) return "";
  } catch (const std::exception& e) {
    why = std::string(": ") + e.what();
  }
  std::string values;
  for (const auto& name : rule.params) {
    auto it = params.find(name);
    if (it == params.end()) continue;
    values += (values.empty() ? ": " : ", ") + name + " is " + show(*it);
  }
  return "breaks rule '" + rule.text + "'" + (why.empty() ? values : why);
}

namespace {

// Why the resolved path `v` of a path param of kind `kind` cannot be what the node reads, or "".
std::string path_problem(const fs::path& v, PathKind kind) {
  std::error_code ec;
  fs::file_status st = fs::status(v, ec);
  const char* want = kind == PathKind::kFile ? "a file" : "a folder";
  if (ec && ec != std::errc::no_such_file_or_directory)
    return "'" + v.string() + "' cannot be checked: " + ec.message();
  if (!fs::exists(st)) return "'" + v.string() + "' is not " + want + ": it does not exist";
  if (kind == PathKind::kFile && !fs::is_regular_file(st)) {
    return "'" + v.string() + "' is not a file: it is " +
           (fs::is_directory(st) ? "a folder" : "a special file");
  }
  if (kind == PathKind::kDir && !fs::is_directory(st))
    return "'" + v.string() + "' is not a folder: it is a file";
  return "";
}

// The shared param check of graphs and the single-node harness: per bad key, what is wrong
// (key "" for the params as a whole). Messages that start "no param" or "needs param" are
// about the node, the others about the value.
nlohmann::json check_params(const Spec& spec, const json& given, const fs::path& base_dir,
                            std::vector<std::pair<std::string, std::string>>& problems) {
  std::vector<std::string> names;
  for (const auto& ps : spec.params()) names.push_back(ps.name);
  json filled = json::object();
  for (const auto& [k, v] : given.items()) {
    const ParamSpec* ps = spec.find_param(k);
    if (!ps) {
      problems.push_back(
          {k, "no param '" + k + "'" + did_you_mean(k, names) + "; params: " + list_names(names)});
      continue;
    }
    std::string expected = ps->check(v);
    if (!expected.empty()) {
      problems.push_back({k, "expected " + expected + ", got " + show(v)});
      continue;
    }
    if (ps->is_required && ps->type == ParamType::kPath && v.get<std::string>().empty()) {
      problems.push_back({k, "expected a path, got \"\" (the param is required)"});
      continue;
    }
    filled[k] = v;
  }
  for (const auto& ps : spec.params()) {
    if (!filled.contains(ps.name)) {
      if (given.contains(ps.name)) continue;  // refused above
      if (ps.is_required) {
        problems.push_back({"", "needs param '" + ps.name + "' (" + ps.expectation() + ": " +
                                    ps.doc + "); it has no default"});
        continue;
      }
      filled[ps.name] = ps.default_value;
    }
    if (ps.type == ParamType::kPath) {
      fs::path v = filled[ps.name].get<std::string>();
      if (!v.empty() && v.is_relative()) {
        v = (base_dir / v).lexically_normal();
        filled[ps.name] = v.string();
      }
      if (!v.empty() && ps.path_kind != PathKind::kAny) {
        if (std::string why = path_problem(v, ps.path_kind); !why.empty())
          problems.push_back({ps.name, why});
      }
    }
  }
  if (problems.empty()) {
    for (const RuleSpec& r : spec.rules()) {
      std::string why = rule_problem(r, filled);
      if (why.empty()) continue;
      // At the first param of the rule the file sets, so the message points into it.
      std::string key;
      for (const auto& name : r.params) {
        if (given.contains(name)) {
          key = name;
          break;
        }
      }
      problems.push_back({key, why});
    }
  }
  return filled;
}

bool about_node(const std::string& why) {
  return why.rfind("no param", 0) == 0 || why.rfind("needs param", 0) == 0 ||
         why.rfind("breaks rule", 0) == 0;
}

void validate_params(NodeDecl& n, const NodeType& t, const GraphDecl& g, Problems& p) {
  std::vector<std::pair<std::string, std::string>> bad;
  json filled = check_params(t.spec, n.params, g.base_dir, bad);
  for (const auto& [k, why] : bad) {
    std::string from_cli = n.overridden.count(k) ? " (from --set " + n.id + "." + k + ")" : "";
    p.add(n.json_path + "/params" + (k.empty() ? "" : "/" + k),
          (about_node(why) ? "node '" + n.id + "' (type '" + n.type + "') " +
                                 (why.rfind("no", 0) == 0 ? "has " : "") + why
                           : why + " (node '" + n.id + "', type '" + n.type + "')") +
              from_cli);
  }
  n.params = std::move(filled);
}

std::string describe_cycle(const GraphDecl& g, const std::vector<bool>& in_cycle_set) {
  // Walk forward edges among the nodes left over by Kahn's algorithm until one repeats.
  std::map<std::string, std::size_t> index;
  for (std::size_t i = 0; i < g.nodes.size(); ++i) index[g.nodes[i].id] = i;
  std::size_t start = 0;
  while (start < g.nodes.size() && !in_cycle_set[start]) ++start;
  std::vector<std::size_t> path;
  std::vector<int> pos(g.nodes.size(), -1);
  std::size_t cur = start;
  while (pos[cur] < 0) {
    pos[cur] = static_cast<int>(path.size());
    path.push_back(cur);
    for (const auto& in : g.nodes[cur].inputs) {  // follow an input back to its producer
      auto it = index.find(in.from_node);
      if (!in.back_edge && it != index.end() && in_cycle_set[it->second]) {
        cur = it->second;
        break;
      }
    }
  }
  std::vector<std::size_t> cycle(path.begin() + pos[cur], path.end());
  std::reverse(cycle.begin(), cycle.end());  // walked against the data flow
  std::rotate(cycle.begin(), std::min_element(cycle.begin(), cycle.end()), cycle.end());
  std::vector<std::string> names;
  for (std::size_t i : cycle) names.push_back(g.nodes[i].id);
  std::string s;
  for (const auto& n : names) s += n + " -> ";
  return s + names.front();
}

// ---- Caps: what flows on each edge, worked out before the first frame ----------------------

// A port's caps with, for each known field, the output port that fixed it and the nodes that
// passed it on since (follows), for messages that name both ends of a mismatch.
struct Traced {
  Caps caps;
  struct Origin {
    std::string port;  // "camera.image"
    std::string where;  // "graph.json:4:5: /nodes/0"
    std::vector<std::string> via;
    bool accepted = false;  // an input's own list, where nothing upstream said more
  };
  Origin encodings, size, length;
};

std::string one_of(const std::vector<std::string>& list) {
  if (list.size() == 1) return list.front();
  return "one of " + list_names(list);
}

std::string size_text(const Caps& c) {
  return std::to_string(c.width) + "x" + std::to_string(c.height);
}

std::string origin_text(const Traced::Origin& o) {
  std::string s = "'" + o.port + "' (" + o.where + ")";
  if (o.accepted) s += ", which takes no other,";
  if (o.via.empty()) return s;
  s += ", passed on by ";
  for (std::size_t i = 0; i < o.via.size(); ++i) {
    s += (i == 0 ? "" : i + 1 == o.via.size() ? " and " : ", ") + ("'" + o.via[i] + "'");
  }
  return s;
}

// Why caps arriving at an input (`got`) cannot meet what it declares (`want`), or "".
std::string caps_problem(const Traced& got, const Caps& want, const std::string& consumer) {
  const Caps& c = got.caps;
  std::string why;
  if (!c.encodings.empty() && !want.encodings.empty()) {
    bool overlap = std::any_of(c.encodings.begin(), c.encodings.end(), [&](const std::string& e) {
      return std::find(want.encodings.begin(), want.encodings.end(), e) != want.encodings.end();
    });
    if (!overlap) {
      why += "'" + consumer + "' takes " + one_of(want.encodings) + ", but gets " +
             one_of(c.encodings) + " from " + origin_text(got.encodings);
    }
  }
  if (c.width > 0 && want.width > 0 && (c.width != want.width || c.height != want.height)) {
    why += (why.empty() ? "" : "; ") + ("'" + consumer + "' takes " + size_text(want) +
                                        " images, but gets " + size_text(c) + " from " +
                                        origin_text(got.size));
  }
  if (c.length > 0 && want.length > 0 && c.length != want.length) {
    why += (why.empty() ? "" : "; ") +
           ("'" + consumer + "' takes vectors of " + std::to_string(want.length) +
            " values, but gets " + std::to_string(c.length) + " from " +
            origin_text(got.length));
  }
  return why;
}

// What an input really sees: what arrives, narrowed by what it accepts (the encodings it
// would refuse at run time cannot pass on).
Traced narrowed(Traced got, const Caps& want, const Traced::Origin& here) {
  if (!want.encodings.empty()) {
    if (got.caps.encodings.empty()) {
      got.caps.encodings = want.encodings;
      got.encodings = here;
      got.encodings.accepted = true;
    } else {
      std::vector<std::string> both;
      for (const auto& e : got.caps.encodings) {
        if (std::find(want.encodings.begin(), want.encodings.end(), e) != want.encodings.end())
          both.push_back(e);
      }
      got.caps.encodings = std::move(both);
    }
  }
  if (got.caps.width == 0 && want.width > 0) {
    got.caps.width = want.width;
    got.caps.height = want.height;
    got.size = here;
    got.size.accepted = true;
  }
  if (got.caps.length == 0 && want.length > 0) {
    got.caps.length = want.length;
    got.length = here;
    got.length.accepted = true;
  }
  return got;
}

// Works the caps out in topological order and checks every edge, back edges last (their
// producer comes later). Only nodes whose type is known and whose params passed take part;
// an edge with an unknown end is not checked.
void check_caps(const GraphDecl& g, const std::vector<const NodeType*>& types,
                const std::vector<bool>& params_ok, const std::vector<std::size_t>& order,
                Problems& p) {
  std::map<std::string, std::size_t> index;
  for (std::size_t i = 0; i < g.nodes.size(); ++i) index.emplace(g.nodes[i].id, i);
  std::vector<std::vector<Traced>> outs(g.nodes.size());
  std::vector<std::vector<Caps>> wants(g.nodes.size());
  std::vector<bool> done(g.nodes.size(), false);
  auto arriving = [&](const InputDecl& in) -> const Traced* {
    auto it = index.find(in.from_node);
    if (it == index.end() || !done[it->second]) return nullptr;
    const Spec& ps = types[it->second]->spec;
    for (std::size_t k = 0; k < ps.outputs().size(); ++k) {
      if (ps.outputs()[k].name == in.from_port) return &outs[it->second][k];
    }
    return nullptr;
  };
  auto check = [&](std::size_t i, const InputDecl& in, const PortSpec& port, const Caps& want) {
    const Traced* got = arriving(in);
    if (!got || port.type == kAnyType) return;
    std::string why = caps_problem(*got, want, g.nodes[i].id + "." + in.port);
    if (!why.empty()) p.add(in.json_path, why);
  };
  for (std::size_t i : order) {
    if (!types[i] || !params_ok[i]) continue;
    const NodeDecl& n = g.nodes[i];
    const Spec& spec = types[i]->spec;
    const Params params(n.id, n.params);
    std::vector<Caps> want;
    std::vector<Traced> out(spec.outputs().size());
    try {
      for (const auto& in : spec.inputs()) want.push_back(in.caps(params));
      for (std::size_t k = 0; k < spec.outputs().size(); ++k) {
        out[k].caps = spec.outputs()[k].caps(params);
      }
    } catch (const std::exception& e) {
      p.add(n.json_path + "/params", "node '" + n.id + "' (type '" + n.type +
                                         "') failed to work out its ports' caps: " + e.what());
      continue;
    }
    const std::string where = g.at(n.json_path);
    const std::string at = where.substr(0, where.size() - 2);  // without the ": "
    std::vector<Traced> seen(spec.inputs().size());
    for (const auto& in : n.inputs) {
      const PortSpec* port = spec.find_input(in.port);
      if (!port) continue;
      const std::size_t k = static_cast<std::size_t>(port - spec.inputs().data());
      if (!in.back_edge) check(i, in, *port, want[k]);
      const Traced* got = in.back_edge ? nullptr : arriving(in);
      seen[k] = narrowed(got ? *got : Traced{}, want[k], {n.id + "." + in.port, at, {}, false});
    }
    for (std::size_t k = 0; k < spec.outputs().size(); ++k) {
      const PortSpec& o = spec.outputs()[k];
      Traced& t = out[k];
      const Traced::Origin here{n.id + "." + o.name, at, {}, false};
      Traced base;
      if (!o.follows_input.empty()) {
        const PortSpec* in = spec.find_input(o.follows_input);
        base = seen[static_cast<std::size_t>(in - spec.inputs().data())];
        for (Traced::Origin* f : {&base.encodings, &base.size, &base.length}) {
          if (!f->port.empty()) f->via.push_back(n.id);
        }
      }
      if (t.caps.encodings.empty()) {
        t.caps.encodings = base.caps.encodings;
        t.encodings = base.encodings;
      } else {
        t.encodings = here;
      }
      if (t.caps.width == 0 && o.keeps_size) {
        t.caps.width = base.caps.width;
        t.caps.height = base.caps.height;
        t.size = base.size;
      } else if (t.caps.width > 0) {
        t.size = here;
      }
      if (t.caps.length == 0) {
        t.caps.length = base.caps.length;
        t.length = base.length;
      } else {
        t.length = here;
      }
    }
    outs[i] = std::move(out);
    wants[i] = std::move(want);
    done[i] = true;
  }
  for (std::size_t i : order) {
    if (!done[i]) continue;
    const Spec& spec = types[i]->spec;
    for (const auto& in : g.nodes[i].inputs) {
      const PortSpec* port = spec.find_input(in.port);
      if (!in.back_edge || !port) continue;
      check(i, in, *port, wants[i][static_cast<std::size_t>(port - spec.inputs().data())]);
    }
  }
}

}  // namespace

json resolve_params(const Spec& spec, const json& given, const std::string& node_id,
                    const fs::path& base_dir) {
  if (!given.is_object()) throw GraphError({"node '" + node_id + "': params must be an object"});
  std::vector<std::pair<std::string, std::string>> bad;
  json filled = check_params(spec, given, base_dir, bad);
  std::vector<std::string> problems;
  for (const auto& [k, why] : bad)
    problems.push_back("node '" + node_id + "': " + (k.empty() ? "" : "param '" + k + "': ") + why);
  if (!problems.empty()) throw GraphError(std::move(problems));
  return filled;
}

void validate(GraphDecl& g, const Registry& registry) {
  // Made, configured and dropped: whatever configure refuses, validate refuses.
  validate(g, registry, [&](std::size_t i, const NodeType& t) {
    const NodeDecl& n = g.nodes[i];
    registry.create(t)->configure(
        Params(n.id, n.params, std::make_shared<NodeLog>(n.id, n.type, n.log_level)));
  });
}

void validate(GraphDecl& g, const Registry& registry, const ConfigureFn& configure) {
  Problems p{g, {}};
  std::vector<std::string> type_names, ids;
  for (const auto* t : registry.types()) type_names.push_back(t->name);
  std::map<std::string, std::size_t> first_at;
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    const auto& n = g.nodes[i];
    auto [it, fresh] = first_at.emplace(n.id, i);
    if (!fresh) {
      p.add(n.json_path + "/id", "duplicate node id '" + n.id + "' (first defined at " +
                                     g.nodes[it->second].json_path + ")");
    } else {
      ids.push_back(n.id);
    }
  }
  std::vector<const NodeType*> types(g.nodes.size(), nullptr);
  std::vector<bool> params_ok(g.nodes.size(), false);
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    auto& n = g.nodes[i];
    types[i] = registry.find(n.type);
    if (!types[i]) {
      p.add(n.json_path + "/type",
            "unknown node type '" + n.type + "'" + did_you_mean(n.type, type_names) +
                "; `kestrel plugins` lists the known types" + registry.failures_note());
      continue;
    }
    const std::size_t before = p.list.size();
    validate_params(n, *types[i], g, p);
    params_ok[i] = p.list.size() == before;
  }
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    auto& n = g.nodes[i];
    const NodeType* t = types[i];
    if (!t) continue;
    std::vector<std::string> in_names;
    for (const auto& ps : t->spec.inputs()) in_names.push_back(ps.name);
    bool forward_input = false;
    for (auto& in : n.inputs) {
      const PortSpec* port = t->spec.find_input(in.port);
      if (!port) {
        p.add(in.json_path, "node '" + n.id + "' (type '" + n.type + "') has no input '" + in.port +
                                "'" + did_you_mean(in.port, in_names) +
                                "; inputs: " + list_names(in_names));
        continue;
      }
      if (!in.sync) in.sync = port->sync_latest ? Sync::kLatest : Sync::kMatch;
      if (!in.back_edge) forward_input = true;
      auto src = first_at.find(in.from_node);
      if (src == first_at.end()) {
        p.add(in.json_path, "input '" + in.port + "' of node '" + n.id + "' is wired to '" +
                                in.from_node + "." + in.from_port + "', but there is no node '" +
                                in.from_node + "'" + did_you_mean(in.from_node, ids));
        continue;
      }
      const NodeType* st = types[src->second];
      if (!st) continue;
      const PortSpec* out = st->spec.find_output(in.from_port);
      if (!out) {
        std::vector<std::string> outs;
        for (const auto& o : st->spec.outputs()) outs.push_back(o.name);
        p.add(in.json_path, "node '" + in.from_node + "' (type '" + st->name +
                                "') has no output '" + in.from_port + "'" +
                                did_you_mean(in.from_port, outs) +
                                "; outputs: " + list_names(outs));
        continue;
      }
      if (out->type != port->type && port->type != kAnyType) {
        p.add(in.json_path, "port type mismatch: '" + in.from_node + "." + in.from_port +
                                "' emits '" + out->type + "' but '" + n.id + "." + in.port +
                                "' takes '" + port->type + "'");
      }
    }
    for (const auto& ps : t->spec.inputs()) {
      bool wired = std::any_of(n.inputs.begin(), n.inputs.end(),
                               [&](const InputDecl& in) { return in.port == ps.name; });
      if (!wired && !ps.is_optional) {
        p.add(n.json_path, "required input '" + ps.name + "' (" + ps.type + ") of node '" + n.id +
                               "' (type '" + n.type + "') is not wired");
      }
    }
    // Only a matched input triggers a set; latest inputs and back edges just join it.
    bool any_match = std::any_of(n.inputs.begin(), n.inputs.end(), [](const InputDecl& in) {
      return in.sync == Sync::kMatch && !in.back_edge;
    });
    if (forward_input && !any_match) {
      p.add(n.json_path + "/inputs", "every wired input of node '" + n.id +
                                         "' is sync latest, so nothing would trigger it; match "
                                         "at least one");
    }
    if (n.max_fps && forward_input) {
      p.add(n.json_path + "/max_fps",
            "max_fps paces sources only, and node '" + n.id +
                "' has wired inputs; set it on its source" +
                (n.overridden.count("max_fps") ? " (from --set " + n.id + ".max_fps)" : ""));
    }
  }
  // What each node checks of its params itself (low <= high, one of three sources set, ...),
  // in file order; only with params that passed the declared checks.
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    if (!types[i] || !params_ok[i]) continue;
    const auto& n = g.nodes[i];
    std::string why;
    try {
      configure(i, *types[i]);
    } catch (const std::exception& e) {
      why = e.what();
    } catch (...) {
      why = "an exception that is not a std::exception";
    }
    if (!why.empty()) {
      p.add(n.json_path + "/params",
            "node '" + n.id + "' (type '" + n.type + "') failed to configure: " + why);
    }
  }
  if (g.nodes.empty()) p.add("/nodes", "a graph needs at least one node");
  if (p.list.empty()) {
    auto order = topological_order(g);
    if (order.size() < g.nodes.size()) {
      std::vector<bool> left(g.nodes.size(), true);
      for (auto i : order) left[i] = false;
      p.add("/nodes", "cycle without a back edge: " + describe_cycle(g, left) +
                          "; mark one of its inputs \"back_edge\": true");
    } else {
      check_caps(g, types, params_ok, order, p);
    }
  }
  if (!p.list.empty()) throw GraphError(std::move(p.list));
}

}  // namespace kestrel
