#include "kestrel/pipeline.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <map>

#include "cpu_pin.hpp"
#include "cv_parallel.hpp"
#include "cycle_clock.hpp"
#include "executor.hpp"
#include "kestrel/clock.hpp"
#include "kestrel/error.hpp"
#include "memory.hpp"
#include "monitor.hpp"
#include "runtime.hpp"

namespace kestrel {

const NodeStats* RunResult::find(const std::string& id) const {
  for (const auto& n : nodes) {
    if (n.id == id) return &n;
  }
  return nullptr;
}

namespace {

std::string fmt_num(double v) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.17g", v);
  return buf;
}

// Chrome Trace Event Format: times in microseconds from the start of the run.
nlohmann::json trace_json(const detail::RtGraph& g, const RunResult& r, std::int64_t t0) {
  using nlohmann::json;
  json events = json::array();
  for (std::size_t k = 0; k < g.threads.size(); ++k) {
    const auto& t = g.threads[k];
    std::string name = t.nodes.size() == 1 ? "worker " + g.nodes[t.nodes[0]].id : "sequential";
    events.push_back(
        {{"name", "thread_name"}, {"ph", "M"}, {"pid", 1}, {"tid", k}, {"args", {{"name", name}}}});
    for (const auto& e : t.events) {
      events.push_back({{"name", g.nodes[e.node].id},
                        {"cat", g.nodes[e.node].type},
                        {"ph", "X"},
                        {"ts", double(e.start_ns - t0) / 1e3},
                        {"dur", double(e.dur_ns) / 1e3},
                        {"pid", 1},
                        {"tid", k}});
    }
  }
  // start() and stop() calls, on a track of their own (the thread that called run()).
  const std::size_t lifecycle_tid = g.threads.size();
  events.push_back({{"name", "thread_name"},
                    {"ph", "M"},
                    {"pid", 1},
                    {"tid", lifecycle_tid},
                    {"args", {{"name", "start/stop"}}}});
  for (const auto& n : g.nodes) {
    const std::pair<const char*, const detail::LivePhase*> phases[] = {{"start", &n.start_phase},
                                                                       {"stop", &n.stop_phase}};
    for (const auto& [phase, p] : phases) {
      if (p->begin_ns == 0) continue;  // never called
      events.push_back({{"name", n.id + " " + phase},
                        {"cat", phase},
                        {"ph", "X"},
                        {"ts", double(p->begin_ns - t0) / 1e3},
                        {"dur", double(p->wall_ns) / 1e3},
                        {"pid", 1},
                        {"tid", lifecycle_tid},
                        {"args",
                         {{"cpu_ms", double(p->cpu_ns) / 1e6},
                          {"alloc_bytes", std::uint64_t(p->alloc_bytes)}}}});
    }
  }
  for (const auto& s : r.series) {
    double ts = s.t_s * 1e6;
    events.push_back(
        {{"name", "rss"}, {"ph", "C"}, {"ts", ts}, {"pid", 1}, {"args", {{"bytes", s.rss_bytes}}}});
    for (std::size_t i = 0; i < s.nodes.size(); ++i) {
      events.push_back({{"name", "live bytes " + g.nodes[i].id},
                        {"ph", "C"},
                        {"ts", ts},
                        {"pid", 1},
                        {"args", {{"bytes", s.nodes[i].live_bytes}}}});
      for (std::size_t k = 0; k < s.nodes[i].queue_depth.size(); ++k) {
        if (g.nodes[i].input_edge[k] < 0) continue;
        events.push_back({{"name", "queue " + g.nodes[i].id + "." + r.nodes[i].inputs[k].port},
                          {"ph", "C"},
                          {"ts", ts},
                          {"pid", 1},
                          {"args", {{"depth", s.nodes[i].queue_depth[k]}}}});
      }
    }
  }
  return {{"traceEvents", events}, {"displayTimeUnit", "ms"}};
}

}  // namespace

struct Pipeline::Impl {
  std::shared_ptr<const Registry> registry;
  GraphDecl decl;
  detail::RtGraph graph;
  detail::RunControl control;
  std::vector<std::shared_ptr<NodeLog>> logs;  // node i's, shared with its Params and Context
  bool ran = false;
  std::atomic<bool> threads_ready{false};  // g.threads may be read (prometheus)
};

Pipeline::Pipeline() : impl_(std::make_unique<Impl>()) { detail::install_cv_parallel(); }

Pipeline::~Pipeline() {
  // Nodes go before the registry reference, packets before nodes.
  if (impl_) {
    for (auto& n : impl_->graph.nodes) {
      n.taps.clear();
      n.ctx.reset();
    }
    std::vector<std::uint32_t> tags;
    for (const auto& n : impl_->graph.nodes) tags.push_back(n.mem_tag);
    impl_->graph.nodes.clear();
    // Once the nodes are gone their tags are free for other nodes; a block of theirs freed
    // later (a tapped packet, a cache) is then ignored, not credited to the tag's next node.
    for (std::uint32_t t : tags) detail::mem::release_tag(t);
  }
}

const GraphDecl& Pipeline::decl() const { return impl_->decl; }

std::unique_ptr<Pipeline> Pipeline::load(const std::filesystem::path& file,
                                         std::shared_ptr<const Registry> registry,
                                         const std::vector<std::string>& sets) {
  return from_decl(parse_graph_file(file), std::move(registry), sets);
}

std::unique_ptr<Pipeline> Pipeline::from_decl(GraphDecl decl,
                                              std::shared_ptr<const Registry> registry,
                                              const std::vector<std::string>& sets) {
  apply_sets(decl, sets);
  std::unique_ptr<Pipeline> p(new Pipeline());
  Impl& im = *p->impl_;
  im.registry = std::move(registry);
  auto& g = im.graph;

  // validate() constructs and configures in file order, once the declared checks passed;
  // these are the nodes that run (its failures are the graph's problems, exit status 2).
  // What a node allocates from its construction on is debited to it.
  // When validation passes every node was configured, so g.nodes[i] is node i.
  detail::mem::ensure_room(decl.nodes.size(), decl.name);
  validate(decl, *im.registry, [&](std::size_t i, const NodeType& type) {
    const NodeType* t = &type;
    const NodeDecl& d = decl.nodes[i];
    detail::RtNode& n = g.nodes.emplace_back();
    n.mem_tag = detail::mem::new_tag(d.id);
    n.id = d.id;
    n.type = d.type;
    auto& log = im.logs.emplace_back(std::make_shared<NodeLog>(d.id, d.type, d.log_level));
    n.ctx = std::make_unique<Context>(d.id, t->spec, log);
    n.input_edge.assign(t->spec.inputs().size(), -1);
    n.out_edges.resize(t->spec.outputs().size());
    n.taps.resize(t->spec.outputs().size());
    n.max_fps = d.max_fps.value_or(0);
    n.live = std::make_unique<detail::LiveParams>();
    n.live->accepted = n.live->applied = d.params;
    n.live->max_fps_accepted = d.max_fps.value_or(decl.executor.max_fps);  // the rate in force
    for (const auto& ps : t->spec.params()) {
      if (ps.is_live) n.live->live.push_back(ps.name);
    }
    n.reentrant = t->spec.is_reentrant();
    n.on_error = d.on_error.value_or(decl.executor.on_error);
    for (std::size_t k = 0; k < t->spec.inputs().size(); ++k) n.stats.inputs.emplace_back();
    detail::mem::TagScope tag(n.mem_tag);
    n.node = im.registry->create(*t);
    n.node->configure(Params(d.id, d.params, log));
  });
  im.decl = std::move(decl);
  g.executor = im.decl.executor;
  std::map<std::string, std::size_t> index;
  for (std::size_t i = 0; i < im.decl.nodes.size(); ++i) index[im.decl.nodes[i].id] = i;
  for (std::size_t i = 0; i < im.decl.nodes.size(); ++i) {
    const NodeDecl& d = im.decl.nodes[i];
    const Spec& to_spec = im.registry->find(d.type)->spec;
    bool forward = false;
    for (const auto& in : d.inputs) {
      std::size_t from = index.at(in.from_node);
      const Spec& from_spec = im.registry->find(im.decl.nodes[from].type)->spec;
      auto port_of = [](const std::vector<PortSpec>& ports, const std::string& name) {
        return static_cast<std::size_t>(
            std::find_if(ports.begin(), ports.end(), [&](auto& p) { return p.name == name; }) -
            ports.begin());
      };
      detail::RtEdge e{from,     port_of(from_spec.outputs(), in.from_port),
                       i,        port_of(to_spec.inputs(), in.port),
                       in.queue, in.policy,
                       *in.sync, in.back_edge};
      g.nodes[i].input_edge[e.to_port] = static_cast<int>(g.edges.size());
      (e.sync == Sync::kMatch ? g.nodes[i].match_inputs : g.nodes[i].latest_inputs)
          .push_back(e.to_port);
      g.nodes[from].out_edges[e.from_port].push_back(g.edges.size());
      g.edges.push_back(e);
      forward = forward || !in.back_edge;
    }
    g.nodes[i].source = !forward;  // validate() saw that a node with inputs has a matched one
  }
  for (auto& n : g.nodes) detail::cache_single_input(n);
  g.order = topological_order(im.decl);
  return p;
}

void Pipeline::tap(const std::string& endpoint, TapFn fn) {
  auto dot = endpoint.find('.');
  std::string id = endpoint.substr(0, dot);
  std::string port = dot == std::string::npos ? "" : endpoint.substr(dot + 1);
  for (auto& n : impl_->graph.nodes) {
    if (n.id != id) continue;
    const Spec& spec = impl_->registry->find(n.type)->spec;
    for (std::size_t i = 0; i < spec.outputs().size(); ++i) {
      if (spec.outputs()[i].name == port) {
        n.taps[i].push_back(std::move(fn));
        return;
      }
    }
    std::vector<std::string> outs;
    for (const auto& o : spec.outputs()) outs.push_back(o.name);
    std::string near = nearest(port, outs);
    throw Error(ErrorCode::kUsage, "tap '" + endpoint + "': node '" + id + "' has no output '" +
                                       port + "'" +
                                       (near.empty() ? "" : " (did you mean '" + near + "'?)"));
  }
  throw Error(ErrorCode::kUsage, "tap '" + endpoint + "': no node '" + id + "' in the graph");
}

std::string Pipeline::prometheus() const {
  const Impl& im = *impl_;
  auto& g = const_cast<detail::RtGraph&>(im.graph);  // only atomics and locked slots are read
  std::vector<double> cpu(g.nodes.size(), 0.0), run;
  if (im.threads_ready.load(std::memory_order_acquire)) {
    std::vector<std::uint64_t> run_ns;
    const std::uint64_t cycles = detail::CycleClock::now();
    for (auto& t : g.threads) {
      t.run_ns(cycles, run_ns);
      run.assign(run_ns.begin(), run_ns.end());
      detail::split_thread_cpu(double(t.cpu_ns()), t.nodes, run, cpu);
    }
    std::vector<std::int64_t> helper, lifecycle;
    detail::process_helper_cpu(g, helper, lifecycle);
    for (std::size_t i = 0; i < g.nodes.size(); ++i) cpu[i] += double(helper[i]);
  }
  std::string out;
  auto family = [&](const char* name, const char* type, const char* help) {
    out += std::string("# HELP ") + name + " " + help + "\n# TYPE " + name + " " + type + "\n";
  };
  auto label = [](const std::string& v) {
    std::string s;
    for (char c : v) {
      if (c == '"' || c == '\\') s += '\\';
      s += c == '\n' ? 'n' : c;
    }
    return s;
  };
  auto node_labels = [&](const detail::RtNode& n) {
    return "node=\"" + label(n.id) + "\",type=\"" + label(n.type) + "\"";
  };
  auto each = [&](const char* name, const char* type, const char* help, auto value) {
    family(name, type, help);
    for (const auto& n : g.nodes)
      out += std::string(name) + "{" + node_labels(n) + "} " + fmt_num(value(n)) + "\n";
  };
  std::size_t idx = 0;
  each("kestrel_node_calls_total", "counter", "process calls",
       [](auto& n) { return double(n.stats.calls); });
  each("kestrel_node_packets_out_total", "counter", "packets emitted",
       [](auto& n) { return double(n.stats.packets_out); });
  each("kestrel_node_errors_total", "counter", "process calls that threw",
       [](auto& n) { return double(n.stats.errors); });
  family("kestrel_node_cpu_seconds_total", "counter",
         "sampled thread CPU time attributed to the node");
  for (const auto& n : g.nodes)
    out += "kestrel_node_cpu_seconds_total{" + node_labels(n) + "} " + fmt_num(cpu[idx++] / 1e9) +
           "\n";
  each("kestrel_node_run_seconds_total", "counter", "wall time inside process",
       [](auto& n) { return double(n.stats.run_ns()) / 1e9; });
  each("kestrel_node_wait_seconds_total", "counter", "time waiting for input or for a tick",
       [](auto& n) { return double(n.stats.wait_ns) / 1e9; });
  each("kestrel_node_blocked_seconds_total", "counter", "time waiting for room downstream",
       [](auto& n) { return double(n.stats.blocked_ns) / 1e9; });
  each("kestrel_node_queued_seconds_total", "counter", "pool: time ready, waiting for a worker",
       [](auto& n) { return double(n.stats.queued_ns) / 1e9; });
  each("kestrel_node_live_bytes", "gauge", "bytes allocated by the node and not yet freed",
       [](auto& n) { return double(detail::mem::read(n.mem_tag).live_bytes); });
  each("kestrel_node_peak_live_bytes", "gauge", "most live bytes at once",
       [](auto& n) { return double(detail::mem::read(n.mem_tag).peak_live_bytes); });
  each("kestrel_node_alloc_bytes_total", "counter", "bytes allocated by the node",
       [](auto& n) { return double(detail::mem::read(n.mem_tag).alloc_bytes); });
  family("kestrel_node_wall_seconds", "summary", "wall time per process call");
  family("kestrel_node_latency_seconds", "summary", "capture time to the end of the node's call");
  for (const auto& n : g.nodes) {
    for (double q : {0.5, 0.99}) {
      out += "kestrel_node_wall_seconds{" + node_labels(n) + ",quantile=\"" + fmt_num(q) + "\"} " +
             fmt_num(n.stats.wall_ns.quantile(q) / 1e9) + "\n";
      out += "kestrel_node_latency_seconds{" + node_labels(n) + ",quantile=\"" + fmt_num(q) +
             "\"} " + fmt_num(n.stats.latency_ns.quantile(q) / 1e9) + "\n";
    }
  }
  family("kestrel_input_received_total", "counter", "packets taken from an input");
  family("kestrel_input_dropped_total", "counter",
         "packets dropped at an input (latest policy, unmatched)");
  family("kestrel_input_queue_depth", "gauge", "packets queued at an input now");
  for (const auto& n : g.nodes) {
    const Spec& spec = im.registry->find(n.type)->spec;
    for (std::size_t k = 0; k < spec.inputs().size(); ++k) {
      if (n.input_edge[k] < 0) continue;
      std::string l = "{" + node_labels(n) + ",port=\"" + label(spec.inputs()[k].name) + "\"} ";
      const auto& in = n.stats.inputs[k];
      out += "kestrel_input_received_total" + l + fmt_num(double(in.received)) + "\n";
      out += "kestrel_input_dropped_total" + l + fmt_num(double(in.dropped)) + "\n";
      out += "kestrel_input_queue_depth" + l + fmt_num(double(in.depth)) + "\n";
    }
  }
  family("kestrel_node_metric", "gauge", "numeric metrics published by nodes (Context::metric)");
  for (const auto& n : g.nodes) {
    for (const auto& [k, v] : detail::ContextAccess::metrics(*n.ctx)) {
      if (!v.is_number()) continue;
      out += "kestrel_node_metric{" + node_labels(n) + ",name=\"" + label(k) + "\"} " +
             fmt_num(v.get<double>()) + "\n";
    }
  }
  family("kestrel_process_resident_bytes", "gauge", "resident set size");
  out += "kestrel_process_resident_bytes " + fmt_num(double(detail::process_rss_bytes())) + "\n";
  family("kestrel_process_cpu_seconds_total", "counter", "process CPU time, user + system");
  out +=
      "kestrel_process_cpu_seconds_total " + fmt_num(double(detail::process_cpu_ns()) / 1e9) + "\n";
  return out;
}

nlohmann::json Pipeline::set_param(const std::string& node, const std::string& param,
                                   const nlohmann::json& value) {
  Impl& im = *impl_;
  detail::RtNode* n = nullptr;
  std::vector<std::string> ids;
  for (auto& x : im.graph.nodes) {
    ids.push_back(x.id);
    if (x.id == node) n = &x;
  }
  // Values as JSON for messages; bytes that are not UTF-8 (a raw request body) as U+FFFD.
  auto text = [](const nlohmann::json& v) {
    return v.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
  };
  auto near = [](const std::string& name, const std::vector<std::string>& names) {
    std::string s = nearest(name, names);
    return s.empty() ? std::string() : " (did you mean '" + s + "'?)";
  };
  if (!n) {
    throw ParamRefused(ParamRefused::kNotFound,
                       "no node '" + node + "' in the graph" + near(node, ids));
  }
  const NodeType& type = *im.registry->find(n->type);
  detail::LiveParams& l = *n->live;
  const std::string who = "node '" + n->id + "' (type '" + n->type + "')";
  auto live_list = [&] {
    std::vector<std::string> names = l.live;
    if (n->source) names.push_back("max_fps");
    std::string s;
    for (const auto& x : names) s += (s.empty() ? "" : ", ") + x;
    return s.empty() ? std::string("it has none") : "its live params: " + s;
  };
  if (param == "max_fps") {
    if (!n->source) {
      throw ParamRefused(ParamRefused::kNotLive,
                         who + ": max_fps paces sources only, and it has wired inputs");
    }
    // Finite and bounded: the period is 1e9 / max_fps nanoseconds in an int64.
    if (!value.is_number() || !(value.get<double>() >= 1e-3 && value.get<double>() <= 1e6)) {
      throw ParamRefused(ParamRefused::kBadValue,
                         who + ": max_fps expected a number in [0.001, 1000000], got " +
                             text(value));
    }
    std::lock_guard lock(l.mu);
    nlohmann::json from = l.max_fps_accepted;
    l.max_fps_accepted = value.get<double>();
    l.queued.push_back({param, from, value});
    n->live_pending.store(true, std::memory_order_release);
    return {{"node", node}, {"param", param}, {"from", from}, {"to", value}};
  }
  const ParamSpec* ps = type.spec.find_param(param);
  if (!ps) {
    std::vector<std::string> names;
    for (const auto& p : type.spec.params()) names.push_back(p.name);
    throw ParamRefused(ParamRefused::kNotFound,
                       who + " has no param '" + param + "'" + near(param, names));
  }
  if (!ps->is_live) {
    throw ParamRefused(ParamRefused::kNotLive, who + ": param '" + param +
                                                   "' is not live (it is read once, at load); " +
                                                   live_list());
  }
  if (std::string want = ps->check(value); !want.empty()) {
    throw ParamRefused(ParamRefused::kBadValue, who + ": param '" + param + "' expected " +
                                                    want + ", got " + text(value));
  }
  nlohmann::json v = value;
  if (ps->type == ParamType::kPath) {
    std::filesystem::path path = v.get<std::string>();
    if (!path.empty() && path.is_relative()) v = (im.decl.base_dir / path).lexically_normal().string();
  }
  // Checked as the file's value is: the rules, then a trial configure of a node made for it,
  // so that what the node would refuse is refused here, to the caller, and not at its next call.
  // The lock orders concurrent changes of one node: each is checked against the one before.
  std::lock_guard lock(l.mu);
  nlohmann::json next = l.accepted;
  nlohmann::json from = next[param];
  next[param] = v;
  for (const RuleSpec& r : type.spec.rules()) {
    if (std::string why = rule_problem(r, next); !why.empty())
      throw ParamRefused(ParamRefused::kBadValue, who + " " + why);
  }
  try {  // silent: what this trial node logs is not the running node's
    im.registry->create(type)->configure(
        Params(n->id, next, std::make_shared<NodeLog>(n->id, n->type, LogLevel::kOff)));
  } catch (const std::exception& e) {
    throw ParamRefused(ParamRefused::kBadValue, who + " refused " + param + " = " + text(v) +
                                                    ": " + e.what());
  }
  l.accepted = std::move(next);
  l.queued.push_back({param, from, v});
  n->live_pending.store(true, std::memory_order_release);
  return {{"node", node}, {"param", param}, {"from", from}, {"to", v}};
}

nlohmann::json Pipeline::live_params() const {
  const Impl& im = *impl_;
  nlohmann::json out = nlohmann::json::object();
  for (const auto& n : im.graph.nodes) {
    std::lock_guard lock(n.live->mu);
    nlohmann::json p = nlohmann::json::object();
    for (const auto& name : n.live->live) p[name] = n.live->accepted[name];
    if (n.source) p["max_fps"] = n.live->max_fps_accepted;
    if (!p.empty()) out[n.id] = std::move(p);
  }
  return out;
}

ParamRefused::ParamRefused(Reason reason, const std::string& message)
    : Error(ErrorCode::kParam, message), reason_(reason) {}
ParamRefused::~ParamRefused() = default;

void Pipeline::set_log_level(const std::string& node, LogLevel level) {
  const Impl& im = *impl_;
  std::vector<std::string> ids;
  for (const auto& log : im.logs) {
    if (log->node_id() == node) {
      log->set_level(level);
      return;
    }
    ids.push_back(log->node_id());
  }
  std::string near = nearest(node, ids);
  throw Error(ErrorCode::kUsage, "log level: no node '" + node + "' in the graph" +
                                     (near.empty() ? "" : " (did you mean '" + near + "'?)"));
}

void Pipeline::request_stop() {
  impl_->control.mark_requested();
  impl_->control.request_stop();
}

void Pipeline::request_abort() {
  impl_->control.mark_requested();
  impl_->control.request_abort();
}

RunResult Pipeline::run(const RunOptions& options) {
  Impl& im = *impl_;
  if (im.ran) throw Error(ErrorCode::kUsage, "a pipeline runs once; load it again to rerun");
  im.ran = true;
  // spdlog makes its registry and default logger on first use. Make them here, before the
  // monitor and the workers start, so that their first log lines find them made (thread
  // creation orders it) rather than racing to make them inside libspdlog.
  spdlog::default_logger_raw();
  std::string kind = options.executor.value_or(im.graph.executor.kind);
  std::unique_ptr<detail::Executor> executor = detail::make_executor(kind);
  for (auto& n : im.graph.nodes) {
    for (std::size_t o = 0; o < n.out_edges.size(); ++o) {
      detail::ContextAccess::set_connected(*n.ctx, o,
                                           !n.out_edges[o].empty() || !n.taps[o].empty());
    }
  }
  detail::CycleClock::calibrate();
  auto& g = im.graph;
  // Before any thread of the run starts, so that the executor's workers and what the nodes
  // start (a middleware's threads) inherit it; the pool's default worker count follows it.
  detail::CpuPin pin(g.executor.cpus, im.decl.source.where(im.decl.file, "/executor/cpus"));
  if (!g.executor.cpus.empty()) {
    spdlog::info("graph '{}': every thread on cpus {}", im.decl.name,
                 detail::cpu_list(g.executor.cpus));
  }
  g.accounting = options.accounting;
  g.trace = options.trace && options.accounting;
  // The threads the monitor samples, as the executor lays them out.
  g.threads.clear();
  executor->plan_threads(g);
  im.threads_ready.store(true, std::memory_order_release);
  std::vector<std::size_t> sources;
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    if (g.nodes[i].source) sources.push_back(i);
  }
  // The monitor covers start() and stop() too: a node that loads a model in start() or fits
  // one in stop() shows its CPU time and memory there.
  g.t0_ns = now_ns();
  detail::Monitor monitor(g, options.accounting ? options.stats_interval_s : 0, sources);
  monitor.start();
  RunResult r;
  if (detail::start_nodes(g, im.control)) {
    monitor.begin_run();
    r = executor->run(g, im.control, options);
    monitor.end_run();
    detail::stop_nodes(g, im.control);
  }
  monitor.finish();
  r.executor = kind;
  r.error = im.control.error();
  r.ok = r.error.empty();
  r.stopped = im.control.requested();
  r.aborted = im.control.aborting();
  r.process = monitor.process;
  r.series = std::move(monitor.series);
  const double end_s = double(now_ns() - g.t0_ns) / 1e9;
  for (auto& n : g.nodes) {
    std::lock_guard lock(n.live->mu);
    for (auto& c : n.live->done) r.param_changes.push_back(std::move(c));
    n.live->done.clear();
    // Accepted too late: the node made no call after it.
    for (auto& c : n.live->queued) {
      r.param_changes.push_back(ParamChange{end_s, n.id, std::move(c.param), std::move(c.from),
                                            std::move(c.to), 0,
                                            "not applied: the node made no call after it"});
    }
    n.live->queued.clear();
  }
  std::stable_sort(r.param_changes.begin(), r.param_changes.end(),
                   [](const ParamChange& a, const ParamChange& b) { return a.t_s < b.t_s; });
  r.memory_attributed = detail::mem::active();
  const detail::mem::HeapPolicy heap = detail::mem::heap_policy();
  r.heap_policy = heap.policy;
  r.heap_trim_threshold = heap.trim_threshold;
  r.heap_mmap_threshold = heap.mmap_threshold;
  double wall_s = r.process.run.wall_s > 0 ? r.process.run.wall_s : double(r.wall_ns) / 1e9;
  auto lifecycle = [](const detail::LivePhase& p) {
    return LifecycleStats{double(p.wall_ns) / 1e9, double(p.cpu_ns) / 1e9, p.alloc_bytes,
                          p.alloc_count};
  };
  for (std::size_t i = 0; i < g.nodes.size(); ++i) {
    const auto& n = g.nodes[i];
    const Spec& spec = im.registry->find(n.type)->spec;
    NodeStats s;
    s.id = n.id;
    s.type = n.type;
    s.calls = n.stats.calls;
    s.packets_out = n.stats.packets_out;
    s.errors = n.stats.errors;
    for (std::size_t k = 0; k < spec.inputs().size(); ++k) {
      const auto& in = n.stats.inputs[k];
      s.inputs.push_back(InputStats{spec.inputs()[k].name, in.received, in.dropped, in.max_depth});
      s.packets_in += in.received;
    }
    s.wall_ns = n.stats.wall_ns;
    s.latency_ns = n.stats.latency_ns;
    s.run_s = double(n.stats.run_ns()) / 1e9;
    s.wait_s = double(n.stats.wait_ns) / 1e9;
    s.blocked_s = double(n.stats.blocked_ns) / 1e9;
    s.queued_s = double(n.stats.queued_ns) / 1e9;
    s.cpu_s = monitor.node_cpu_ns[i] / 1e9;
    s.cpu_share = wall_s > 0 ? s.cpu_s / wall_s : 0;
    s.start = lifecycle(n.start_phase);
    s.stop = lifecycle(n.stop_phase);
    auto mem = detail::mem::read(n.mem_tag);
    s.alloc_bytes = mem.alloc_bytes;
    s.alloc_count = mem.alloc_count;
    s.live_bytes = mem.live_bytes;
    s.peak_live_bytes = mem.peak_live_bytes;
    s.allocs_per_packet = monitor.node_allocs_per_call[i];
    s.metrics = detail::ContextAccess::metrics(*n.ctx);
    r.nodes.push_back(std::move(s));
  }
  if (g.trace) r.trace = trace_json(g, r, monitor.t0_ns());
  return r;
}

}  // namespace kestrel
