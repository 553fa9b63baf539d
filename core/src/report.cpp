#include "kestrel/report.hpp"

#include <unistd.h>

#include <fstream>
#include <set>

#include "kestrel/error.hpp"

using nlohmann::json;

namespace kestrel {

namespace {

json histogram_json(const Histogram& h) {
  return {{"count", h.count()},      {"mean", h.mean()},        {"p50", h.quantile(0.5)},
          {"p95", h.quantile(0.95)}, {"p99", h.quantile(0.99)}, {"max", h.max()}};
}

// The graph as drawn in the HTML page: nodes and edges with ports.
json graph_json(const GraphDecl& g) {
  json nodes = json::array(), edges = json::array();
  for (const auto& n : g.nodes) {
    nodes.push_back({{"id", n.id}, {"type", n.type}});
    for (const auto& in : n.inputs) {
      edges.push_back({{"from", in.from_node},
                       {"from_port", in.from_port},
                       {"to", n.id},
                       {"to_port", in.port},
                       {"back_edge", in.back_edge}});
    }
  }
  return {{"name", g.name},
          {"file", g.file},
          {"executor", g.executor.kind},
          {"max_fps", g.executor.max_fps},
          {"nodes", nodes},
          {"edges", edges}};
}

}  // namespace

json report_json(const RunResult& r, const GraphDecl& g) {
  json graph = graph_json(g);
  graph["executor"] = r.executor;
  const ProcessStats& p = r.process;
  json sinks = json::object();
  json nodes = json::object();
  std::set<std::string> consumed;  // nodes whose outputs someone reads; the others are sinks
  for (const auto& n : g.nodes) {
    for (const auto& in : n.inputs) consumed.insert(in.from_node);
  }
  for (std::size_t i = 0; i < r.nodes.size(); ++i) {
    const NodeStats& n = r.nodes[i];
    json inputs = json::object();
    for (const auto& in : n.inputs) {
      inputs[in.port] = {
          {"received", in.received}, {"dropped", in.dropped}, {"max_depth", in.max_depth}};
    }
    json metrics = json::object();
    for (const auto& [k, v] : n.metrics) metrics[k] = v;
    nodes[n.id] = {{"type", n.type},
                   {"calls", n.calls},
                   {"packets_in", n.packets_in},
                   {"packets_out", n.packets_out},
                   {"errors", n.errors},
                   {"dropped", n.dropped()},
                   {"inputs", inputs},
                   {"wall_ns", histogram_json(n.wall_ns)},
                   {"latency_ns", histogram_json(n.latency_ns)},
                   {"run_s", n.run_s},
                   {"wait_s", n.wait_s},
                   {"blocked_s", n.blocked_s},
                   {"cpu_s", n.cpu_s},
                   {"cpu_share", n.cpu_share},
                   {"alloc_bytes", n.alloc_bytes},
                   {"alloc_count", n.alloc_count},
                   {"live_bytes", n.live_bytes},
                   {"peak_live_bytes", n.peak_live_bytes},
                   {"allocs_per_packet", n.allocs_per_packet},
                   {"metrics", metrics}};
    if (!consumed.count(n.id)) {  // a sink: end-to-end latency
      sinks[n.id] = {{"latency_p50_ns", n.latency_ns.quantile(0.5)},
                     {"latency_p99_ns", n.latency_ns.quantile(0.99)}};
    }
  }
  json series = json::array();
  for (const auto& s : r.series) {
    json sn = json::object();
    for (std::size_t i = 0; i < s.nodes.size() && i < r.nodes.size(); ++i) {
      const auto& x = s.nodes[i];
      sn[r.nodes[i].id] = {
          {"cpu_share", x.cpu_share},           {"calls", x.calls},
          {"live_bytes", x.live_bytes},         {"latency_p50_ns", x.latency_p50_ns},
          {"latency_p99_ns", x.latency_p99_ns}, {"queue_depth", x.queue_depth}};
    }
    series.push_back({{"t_s", s.t_s},
                      {"cpu_share", s.cpu_share},
                      {"core_busy", s.core_busy},
                      {"rss_bytes", s.rss_bytes},
                      {"fps", s.fps},
                      {"nodes", sn}});
  }
  return {{"kestrel", kVersion},
          {"graph", graph},
          {"process",
           {{"ok", r.ok},
            {"error", r.error},
            {"stopped", r.stopped},
            {"wall_s", p.wall_s},
            {"cpu_s", p.cpu_s},
            {"cpu_share", p.cpu_share},
            {"core_busy", p.core_busy},
            {"rss_bytes", p.rss_bytes},
            {"peak_rss_bytes", p.peak_rss_bytes},
            {"target_fps", p.target_fps},
            {"achieved_fps", p.achieved_fps},
            {"memory_attributed", r.memory_attributed},
            {"sinks", sinks}}},
          {"nodes", nodes},
          {"series", series}};
}

void write_file(const std::filesystem::path& path, const std::string& content) {
  std::filesystem::path tmp = path;
  tmp += ".tmp." + std::to_string(getpid());
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    out << content;
    out.flush();
    if (!out) {
      std::error_code ec;
      std::filesystem::remove(tmp, ec);
      throw Error(ErrorCode::kIo, "cannot write '" + path.string() + "'");
    }
  }
  std::error_code ec;
  std::filesystem::rename(tmp, path, ec);
  if (ec) {
    std::filesystem::remove(tmp, ec);
    throw Error(ErrorCode::kIo, "cannot write '" + path.string() + "': " + ec.message());
  }
}

}  // namespace kestrel
