#include "kestrel/report.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstring>
#include <set>

#include "kestrel/error.hpp"

using nlohmann::json;

namespace kestrel {

namespace {

json lifecycle_json(const LifecycleStats& l) {
  return {{"wall_s", l.wall_s},
          {"cpu_s", l.cpu_s},
          {"alloc_bytes", l.alloc_bytes},
          {"alloc_count", l.alloc_count}};
}

json phase_json(const PhaseTimes& p) { return {{"wall_s", p.wall_s}, {"cpu_s", p.cpu_s}}; }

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
  json out = {{"name", g.name},
              {"file", g.file},
              {"executor", g.executor.kind},
              {"max_fps", g.executor.max_fps},
              {"nodes", nodes},
              {"edges", edges}};
  if (!g.executor.cpus.empty()) out["cpus"] = g.executor.cpus;
  return out;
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
                   {"queued_s", n.queued_s},
                   {"cpu_s", n.cpu_s},
                   {"cpu_share", n.cpu_share},
                   {"start", lifecycle_json(n.start)},
                   {"stop", lifecycle_json(n.stop)},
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
  json changes = json::array();
  for (const auto& c : r.param_changes) {
    json one = {{"t_s", c.t_s}, {"node", c.node}, {"param", c.param},
                {"from", c.from}, {"to", c.to},   {"seq", c.seq}};
    if (!c.error.empty()) one["error"] = c.error;
    changes.push_back(std::move(one));
  }
  json series = json::array();
  for (const auto& s : r.series) {
    json sn = json::object();
    for (std::size_t i = 0; i < s.nodes.size() && i < r.nodes.size(); ++i) {
      const auto& x = s.nodes[i];
      json metrics = json::object();
      for (const auto& [k, v] : x.metrics) metrics[k] = v;
      sn[r.nodes[i].id] = {{"cpu_share", x.cpu_share},
                           {"calls", x.calls},
                           {"live_bytes", x.live_bytes},
                           {"latency_p50_ns", x.latency_p50_ns},
                           {"latency_p99_ns", x.latency_p99_ns},
                           {"queue_depth", x.queue_depth},
                           {"metrics", metrics}};
      if (!x.params.empty()) {
        json params = json::object();
        for (const auto& [k, v] : x.params) params[k] = v;
        sn[r.nodes[i].id]["params"] = std::move(params);
      }
    }
    series.push_back({{"t_s", s.t_s},
                      {"phase", s.phase},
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
            {"phases",
             {{"start", phase_json(p.start)},
              {"run", phase_json(p.run)},
              {"stop", phase_json(p.stop)}}},
            {"core_busy", p.core_busy},
            {"rss_bytes", p.rss_bytes},
            {"peak_rss_bytes", p.peak_rss_bytes},
            {"target_fps", p.target_fps},
            {"achieved_fps", p.achieved_fps},
            {"memory_attributed", r.memory_attributed},
            {"heap",
             {{"policy", r.heap_policy},
              {"trim_threshold_bytes", r.heap_trim_threshold},
              {"mmap_threshold_bytes", r.heap_mmap_threshold}}},
            {"sinks", sinks}}},
          {"nodes", nodes},
          {"param_changes", changes},
          {"series", series}};
}

void write_file(const std::filesystem::path& path, const std::string& content) {
  // A temporary file beside the target (same file system, so the rename is atomic), written
  // in full and flushed to the disk before it is renamed over the target, then the folder
  // flushed so that the rename itself lasts: after a full disk, a crash or a power cut the
  // target is the old file or the new one, never part of one.
  static std::atomic<unsigned> serial{0};
  std::filesystem::path tmp = path;
  tmp += ".tmp." + std::to_string(getpid()) + "." + std::to_string(serial++);
  auto fail = [&](int err, bool remove_tmp) {
    if (remove_tmp) ::unlink(tmp.c_str());
    throw Error(ErrorCode::kIo, "cannot write '" + path.string() + "': " + std::strerror(err));
  };
  int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
  if (fd < 0 && errno == EEXIST) {  // left by a process of the same pid that died writing
    ::unlink(tmp.c_str());
    fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0666);
  }
  if (fd < 0) fail(errno, false);
  const char* p = content.data();
  std::size_t left = content.size();
  while (left > 0) {
    ssize_t n = ::write(fd, p, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      int err = n < 0 ? errno : EIO;
      ::close(fd);
      fail(err, true);
    }
    p += n;
    left -= static_cast<std::size_t>(n);
  }
  if (::fsync(fd) != 0) {
    int err = errno;
    ::close(fd);
    fail(err, true);
  }
  if (::close(fd) != 0) fail(errno, true);
  if (::rename(tmp.c_str(), path.c_str()) != 0) fail(errno, true);
  std::filesystem::path dir = path.parent_path();
  int dfd = ::open(dir.empty() ? "." : dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (dfd >= 0) {
    // Some file systems cannot flush a folder (EINVAL): the file is in place all the same.
    int r = ::fsync(dfd), err = errno;
    ::close(dfd);
    if (r != 0 && err != EINVAL) fail(err, false);
  }
}

}  // namespace kestrel
