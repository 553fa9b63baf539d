#include "kestrel/pipeline.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <map>

#include "cycle_clock.hpp"
#include "kestrel/clock.hpp"
#include "kestrel/error.hpp"
#include "runtime.hpp"

namespace kestrel {

const NodeStats* RunResult::find(const std::string& id) const {
  for (const auto& n : nodes) {
    if (n.id == id) return &n;
  }
  return nullptr;
}

struct Pipeline::Impl {
  std::shared_ptr<const Registry> registry;
  GraphDecl decl;
  detail::RtGraph graph;
  detail::RunControl control;
  bool ran = false;
};

Pipeline::Pipeline() : impl_(std::make_unique<Impl>()) {}

Pipeline::~Pipeline() {
  // Nodes go before the registry reference, packets before nodes.
  if (impl_) {
    for (auto& n : impl_->graph.nodes) {
      n.taps.clear();
      n.ctx.reset();
    }
    impl_->graph.nodes.clear();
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
  validate(decl, *registry);
  std::unique_ptr<Pipeline> p(new Pipeline());
  Impl& im = *p->impl_;
  im.registry = std::move(registry);
  im.decl = std::move(decl);
  auto& g = im.graph;
  g.executor = im.decl.executor;
  std::map<std::string, std::size_t> index;
  for (std::size_t i = 0; i < im.decl.nodes.size(); ++i) index[im.decl.nodes[i].id] = i;

  // Everything was checked above; construct and configure in file order.
  g.nodes.resize(im.decl.nodes.size());
  for (std::size_t i = 0; i < im.decl.nodes.size(); ++i) {
    const NodeDecl& d = im.decl.nodes[i];
    const NodeType* t = im.registry->find(d.type);
    detail::RtNode& n = g.nodes[i];
    n.id = d.id;
    n.type = d.type;
    n.ctx = std::make_unique<Context>(d.id, t->spec);
    n.input_edge.assign(t->spec.inputs().size(), -1);
    n.input_sync.assign(t->spec.inputs().size(), Sync::kMatch);
    n.out_edges.resize(t->spec.outputs().size());
    n.taps.resize(t->spec.outputs().size());
    n.max_fps = d.max_fps.value_or(0);
    n.on_error = d.on_error.value_or(im.decl.executor.on_error);
    n.stats.id = d.id;
    n.stats.type = d.type;
    for (const auto& ps : t->spec.inputs()) n.stats.inputs.push_back(InputStats{ps.name, 0, 0, 0});
    try {
      n.node = im.registry->create(*t);
      n.node->configure(Params(d.id, d.params));
    } catch (const std::exception& e) {
      throw Error(ErrorCode::kNode, im.decl.at(d.json_path) + "node '" + d.id + "' (type '" +
                                        d.type + "') failed to configure: " + e.what());
    }
  }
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
      g.nodes[i].input_sync[e.to_port] = e.sync;
      (e.sync == Sync::kMatch ? g.nodes[i].match_inputs : g.nodes[i].latest_inputs).push_back(e.to_port);
      g.nodes[from].out_edges[e.from_port].push_back(g.edges.size());
      g.edges.push_back(e);
      forward = forward || !in.back_edge;
    }
    g.nodes[i].source = !forward;
    if (forward && g.nodes[i].match_inputs.empty()) {
      throw GraphError({im.decl.at(d.json_path + "/inputs") + "every wired input of node '" +
                        d.id + "' is sync latest, so nothing would trigger it; match at least one"});
    }
  }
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
                                       port + "'" + (near.empty() ? "" : " (did you mean '" + near + "'?)"));
  }
  throw Error(ErrorCode::kUsage, "tap '" + endpoint + "': no node '" + id + "' in the graph");
}

void Pipeline::request_stop() {
  impl_->control.mark_requested();
  impl_->control.request_stop();
}

RunResult Pipeline::run(const RunOptions& options) {
  Impl& im = *impl_;
  if (im.ran) throw Error(ErrorCode::kUsage, "a pipeline runs once; load it again to rerun");
  im.ran = true;
  std::string kind = options.executor.value_or(im.graph.executor.kind);
  if (kind != "sequential" && kind != "pipelined") {
    throw Error(ErrorCode::kUsage, "unknown executor '" + kind + "' (sequential or pipelined)");
  }
  for (auto& n : im.graph.nodes) {
    for (std::size_t o = 0; o < n.out_edges.size(); ++o) {
      detail::ContextAccess::set_connected(*n.ctx, o, !n.out_edges[o].empty() || !n.taps[o].empty());
    }
  }
  detail::CycleClock::calibrate();
  RunResult r;
  if (detail::start_nodes(im.graph, im.control)) {
    r = kind == "pipelined" ? detail::run_pipelined(im.graph, im.control, options)
                            : detail::run_sequential(im.graph, im.control, options);
    detail::stop_nodes(im.graph, im.control);
  }
  r.executor = kind;
  r.error = im.control.error();
  r.ok = r.error.empty();
  r.stopped = im.control.requested();
  for (const auto& n : im.graph.nodes) r.nodes.push_back(n.stats);
  return r;
}

}  // namespace kestrel
