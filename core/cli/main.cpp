// The `kestrel` runner: parse arguments, call the core API, print.
#include <fcntl.h>
#include <signal.h>
#include <spdlog/sinks/basic_file_sink.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <iostream>
#include <kestrel/graph.hpp>
#include <kestrel/log.hpp>
#include <kestrel/metrics_server.hpp>
#include <kestrel/pipeline.hpp>
#include <kestrel/registry.hpp>
#include <kestrel/report.hpp>
#include <kestrel/skeleton.hpp>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

namespace {

constexpr int kOk = 0, kRunFailed = 1, kBadInput = 2;

const char* kUsage = R"(usage: kestrel <command> [options]

Commands:
  run GRAPH       run a graph until end of stream, a limit or SIGINT/SIGTERM
  validate GRAPH...  check graph files without running them
  plugins         list every node type with its ports and params
  schema          print the JSON Schema for graph files
  dot GRAPH       print the wired graph as Graphviz DOT
  report RUN.json --html OUT.html   make the HTML page from a saved run report
  new-plugin NAME --dir PATH        write the skeleton of an out-of-tree plugin
  help            this text

Common options:
  --plugin-path DIR   search DIR for plugins first (repeatable); then KESTREL_PLUGIN_PATH,
                      the plugin folder beside libkestrel, the install prefix
  --log-level LEVEL   trace, debug, info (default), warn, error, off
  --log-level NODE=LEVEL  that node's level, finer or coarser than the rest (repeatable);
                      its lines start "node 'NODE' (TYPE): "
  --log-file PATH     also write the log to PATH

Exit status: 0 ok, 1 the run failed (a node threw, start failed, an output not written),
2 bad usage or invalid graph, 130/143 a run stopped at once by a second SIGINT/SIGTERM.
`kestrel <command> --help` describes one command.
)";

const std::map<std::string, std::string> kCommandHelp = {
    {"run", R"(usage: kestrel run GRAPH [options]
  --set NODE.PARAM=VALUE   override a param (VALUE is JSON, else a string); repeatable.
                           NODE.max_fps, NODE.on_error and NODE.log_level set those
                           node keys;
                           executor.KEY sets an executor key (kind, max_fps, on_error,
                           spin_us, anticipate_us, threads), e.g. --set executor.max_fps=10
  --frames N               stop each source after N ticks
  --duration SECONDS       stop sources after this long
  --executor KIND          sequential, pipelined or pool (overrides the graph file)
  --stats-interval SECONDS time-series sample and log line period, 0.05 to 3600
                           (default 5; 0: none)
  --report FILE            write the run report (schemas/report.schema.json)
  --trace FILE             write every node call as a Chrome trace (opens in Perfetto)
  --html FILE              write a self-contained HTML page with plots over time
  --metrics [HOST:]PORT    serve Prometheus metrics at /metrics (loopback unless HOST given)
  --control [HOST:]PORT    live params: GET /params, POST /params/NODE/PARAM with the value
                           as the body (loopback unless HOST given)
  --no-accounting          skip per-node CPU, memory and latency (for overhead benchmarks)
  --plugin-path DIR, --log-level LEVEL, --log-file PATH
The folders of --report, --trace and --html are created, and each file is checked
writable, before the graph loads (exit 2 if one is not); after the run one that cannot be
written does not keep the others from being written (each failure reported, exit 1). A file
is replaced whole or not at all.
Prints a per-node summary at the end. SIGINT or SIGTERM stops the sources; queued packets
drain, every node is closed and the outputs are written. A second SIGINT or SIGTERM stops at
once: queued packets are discarded (counted as dropped), every started node is still
stopped, the summary and outputs are still written, and the exit status is 130 (SIGINT) or
143 (SIGTERM). Before the graph has loaded, one signal ends the runner at once (130/143).
Exit status: 0 ok (also when stopped by one signal), 1 run failed or an output not written,
2 invalid graph, usage or output path, 130/143 stopped at once by a second signal.
)"},
    {"validate", R"(usage: kestrel validate GRAPH... [--set NODE.PARAM=VALUE]... [--plugin-path DIR]
Checks each graph file as `run` does before its first frame, without starting anything: the
JSON (nesting at most 256 levels, no repeated keys), node types, ports, port types, params
(type, range, choices, required ones set, the files and folders that input params name
exist), wiring, sync, cycles; then constructs and configures every node, so that what a
node's configure refuses (gray_slice low > high, say) is reported at its /nodes/N/params.
No node is started: nothing is opened or written. `--set` as for run (executor.KEY too).
Prints "GRAPH: ok" or every problem with file:line:col and JSON path.
Exit status: 0 all valid, 2 any invalid.
)"},
    {"plugins", R"(usage: kestrel plugins [TYPE...] [--json] [--plugin-path DIR]
Without TYPE: every node type found, one line each (name, plugin, first line of its doc).
With TYPE...: those types in full: plugin file, doc, ports with types, params with type,
default, range and doc. --json prints every type in full as JSON. Plugin files that could
not be loaded are warned about on stderr (file and reason); the rest are listed.
)"},
    {"schema", R"(usage: kestrel schema [--plugin-path DIR]
Prints the JSON Schema (draft-07) for graph files, with a branch per node type so that an
editor completes and checks params. schemas/graph.schema.json is this output.
)"},
    {"new-plugin", R"(usage: kestrel new-plugin NAME --dir PATH
Writes an out-of-tree plugin under PATH: CMakeLists.txt (find_package(Kestrel)), one node in
src/NAME.cpp, a harness test in tests/NAME_test.cpp, a graph in graphs/NAME.json and a
README. It builds and passes its test as generated. Nothing is written if a file exists.
)"},
    {"report", R"(usage: kestrel report RUN.json --html OUT.html
Makes the HTML page of `kestrel run --html` from a report saved with --report.
)"},
    {"dot", R"(usage: kestrel dot GRAPH [--set NODE.PARAM=VALUE]... [--plugin-path DIR]
Prints the validated graph as Graphviz DOT, port names and types on the edges; back edges
are dashed. Render with `kestrel dot g.json | dot -Tsvg > g.svg`.
)"},
};

struct UsageError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

struct Args {
  std::string command;
  std::vector<std::string> positional, sets, plugin_paths;
  std::optional<std::uint64_t> frames;
  std::optional<double> duration;
  std::optional<std::string> executor, log_file, report, trace, html, metrics, control, dir;
  double stats_interval = 5;
  bool accounting = true;
  std::string log_level = "info";
  std::vector<std::pair<std::string, kestrel::LogLevel>> node_log_levels;  // NODE=LEVEL
  bool json = false, help = false;
};

std::uint64_t parse_count(const std::string& flag, const std::string& v) {
  try {
    std::size_t used = 0;
    long long n = std::stoll(v, &used);
    if (used == v.size() && n >= 0) return static_cast<std::uint64_t>(n);
  } catch (const std::exception&) {
  }
  throw UsageError(flag + " expects a non-negative integer, got '" + v + "'");
}

// A finite number, or nullopt.
std::optional<double> parse_number(const std::string& v) {
  try {
    std::size_t used = 0;
    double d = std::stod(v, &used);
    if (used == v.size() && std::isfinite(d)) return d;
  } catch (const std::exception&) {
  }
  return std::nullopt;
}

// At most ~31 years: the end of a run in steady-clock nanoseconds stays within 64 bits.
constexpr double kMaxSeconds = 1e9;

double parse_seconds(const std::string& flag, const std::string& v) {
  auto d = parse_number(v);
  if (d && *d > 0 && *d <= kMaxSeconds) return *d;
  throw UsageError(flag + " expects a positive number of seconds (at most 1e9), got '" + v + "'");
}

// 0: no samples. Otherwise bounded below, since every interval samples every node and logs
// a line (1e-9 s gave thousands of lines a second and a growing series), and above by an
// hour, beyond which most runs' series would hold their end sample alone.
double parse_stats_interval(const std::string& flag, const std::string& v) {
  auto d = parse_number(v);
  if (d && (*d == 0 || (*d >= 0.05 && *d <= 3600))) return *d;
  throw UsageError(flag + " expects 0 (no samples) or seconds in [0.05, 3600], got '" + v + "'");
}

// Options that take one string value, stored as given.
const std::map<std::string, std::optional<std::string> Args::*> kStringFlags = {
    {"--executor", &Args::executor},
    {"--log-file", &Args::log_file},
    {"--report", &Args::report},
    {"--trace", &Args::trace},
    {"--html", &Args::html},
    {"--metrics", &Args::metrics},
    {"--control", &Args::control},
    {"--dir", &Args::dir}};

// --log-level LEVEL is the runner's; --log-level NODE=LEVEL one node's (node ids have no '=').
void parse_log_level_flag(Args& a, const std::string& v) {
  auto eq = v.find('=');
  if (eq == std::string::npos) {
    a.log_level = v;
    return;
  }
  auto level = kestrel::parse_log_level(v.substr(eq + 1));
  if (eq == 0 || !level) {
    throw UsageError(
        "--log-level expects LEVEL or NODE=LEVEL, LEVEL one of trace, debug, info, "
        "warn, error or off, got '" +
        v + "'");
  }
  a.node_log_levels.emplace_back(v.substr(0, eq), *level);
}

Args parse_args(int argc, char** argv) {
  Args a;
  if (argc < 2) throw UsageError("no command given");
  a.command = argv[1];
  for (int i = 2; i < argc; ++i) {
    std::string s = argv[i];
    auto value = [&]() -> std::string {
      if (i + 1 >= argc) throw UsageError(s + " needs a value");
      return argv[++i];
    };
    if (auto f = kStringFlags.find(s); f != kStringFlags.end())
      a.*(f->second) = value();
    else if (s == "--help" || s == "-h")
      a.help = true;
    else if (s == "--set")
      a.sets.push_back(value());
    else if (s == "--plugin-path")
      a.plugin_paths.push_back(value());
    else if (s == "--frames")
      a.frames = parse_count(s, value());
    else if (s == "--duration")
      a.duration = parse_seconds(s, value());
    else if (s == "--log-level")
      parse_log_level_flag(a, value());
    else if (s == "--json")
      a.json = true;
    else if (s == "--no-accounting")
      a.accounting = false;
    else if (s == "--stats-interval")
      a.stats_interval = parse_stats_interval(s, value());
    else if (s.rfind("--", 0) == 0)
      throw UsageError("unknown option '" + s + "'");
    else
      a.positional.push_back(s);
  }
  return a;
}

void setup_logging(const Args& a) {
  auto level = spdlog::level::from_str(a.log_level);
  if (level == spdlog::level::off && a.log_level != "off") {
    throw UsageError("--log-level expects trace, debug, info, warn, error or off, got '" +
                     a.log_level + "'");
  }
  std::vector<spdlog::sink_ptr> sinks{std::make_shared<spdlog::sinks::stderr_color_sink_mt>()};
  if (a.log_file) {
    sinks.push_back(std::make_shared<spdlog::sinks::basic_file_sink_mt>(*a.log_file, true));
  }
  auto logger = std::make_shared<spdlog::logger>("kestrel", sinks.begin(), sinks.end());
  logger->set_level(level);
  logger->set_pattern("[%H:%M:%S.%e] [%^%l%$] %v");
  spdlog::set_default_logger(logger);
}

// --log-level NODE=LEVEL, as the node key log_level (so configure logs at it too); after
// --set, so the flag named for it wins. A node the graph lacks is an error naming the nearest.
void apply_node_log_levels(kestrel::GraphDecl& g, const Args& a) {
  std::vector<std::string> ids;
  for (const auto& n : g.nodes) ids.push_back(n.id);
  for (const auto& [id, level] : a.node_log_levels) {
    auto it = std::find_if(g.nodes.begin(), g.nodes.end(), [&](auto& n) { return n.id == id; });
    if (it == g.nodes.end()) {
      std::string near = kestrel::nearest(id, ids);
      throw kestrel::Error(kestrel::ErrorCode::kUsage,
                           "--log-level '" + id + "=" + kestrel::log_level_name(level) +
                               "': no node '" + id + "' in " + g.file +
                               (near.empty() ? "" : " (did you mean '" + near + "'?)"));
    }
    it->log_level = level;
  }
}

// Parses GRAPH and applies --set and --log-level NODE=LEVEL.
kestrel::GraphDecl parse_graph(const std::string& file, const Args& a) {
  kestrel::GraphDecl g = kestrel::parse_graph_file(file);
  kestrel::apply_sets(g, a.sets);
  apply_node_log_levels(g, a);
  return g;
}

std::shared_ptr<kestrel::Registry> load_registry(const Args& a) {
  auto r = std::make_shared<kestrel::Registry>();
  r->load(kestrel::Registry::search_dirs(a.plugin_paths));
  return r;
}

void print_summary(const kestrel::RunResult& r) {
  std::printf("%-16s %-18s %9s %9s %8s %7s %10s %10s %10s %7s %11s %11s\n", "node", "type", "calls",
              "out", "dropped", "errors", "p50 us", "p99 us", "max us", "cpu %", "peak kB",
              "lat p50 ms");
  for (const auto& n : r.nodes) {
    std::uint64_t dropped = 0;
    for (const auto& in : n.inputs) dropped += in.dropped;
    std::printf("%-16s %-18s %9llu %9llu %8llu %7llu %10.1f %10.1f %10.1f %7.1f %11.1f %11.3f\n",
                n.id.c_str(), n.type.c_str(), (unsigned long long)n.calls,
                (unsigned long long)n.packets_out, (unsigned long long)dropped,
                (unsigned long long)n.errors, n.wall_ns.quantile(0.5) / 1e3,
                n.wall_ns.quantile(0.99) / 1e3, double(n.wall_ns.max()) / 1e3, n.cpu_share * 100,
                double(n.peak_live_bytes) / 1e3, n.latency_ns.quantile(0.5) / 1e6);
    for (const auto& [k, v] : n.metrics)
      std::printf("  %s.%s = %s\n", n.id.c_str(), k.c_str(),
                  v.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace).c_str());
  }
  // start() and stop() run outside the process calls above: a model loaded or fitted there.
  std::printf("%-16s %10s %10s %10s %10s %10s %10s\n", "node", "start ms", "cpu ms", "alloc kB",
              "stop ms", "cpu ms", "alloc kB");
  for (const auto& n : r.nodes) {
    std::printf("%-16s %10.1f %10.1f %10.1f %10.1f %10.1f %10.1f\n", n.id.c_str(),
                n.start.wall_s * 1e3, n.start.cpu_s * 1e3, double(n.start.alloc_bytes) / 1e3,
                n.stop.wall_s * 1e3, n.stop.cpu_s * 1e3, double(n.stop.alloc_bytes) / 1e3);
  }
  const auto& p = r.process;
  std::printf("process: wall %.2f s, cpu %.2f s (%.1f%% of a core) since it started, fps %.1f",
              p.wall_s, p.cpu_s, p.cpu_share * 100, p.achieved_fps);
  if (p.target_fps > 0) std::printf(" (target %g)", p.target_fps);
  std::printf(", rss %.1f MB (peak %.1f MB)\n", double(p.rss_bytes) / 1e6,
              double(p.peak_rss_bytes) / 1e6);
  std::printf(
      "phases: start %.3f s (cpu %.3f s), run %.3f s (cpu %.3f s), stop %.3f s (cpu %.3f s)\n",
      p.start.wall_s, p.start.cpu_s, p.run.wall_s, p.run.cpu_s, p.stop.wall_s, p.stop.cpu_s);
  std::printf("executor %s, wall %.3f s%s\n", r.executor.c_str(), double(r.wall_ns) / 1e9,
              r.aborted   ? ", stopped at once by signal (queued packets dropped)"
              : r.stopped ? ", stopped by signal"
                          : "");
}

// SIGINT and SIGTERM, which the runner takes as requests to stop.
sigset_t stop_signals() {
  sigset_t set;
  sigemptyset(&set);
  sigaddset(&set, SIGINT);
  sigaddset(&set, SIGTERM);
  return set;
}

const char* signal_name(int sig) { return sig == SIGINT ? "SIGINT" : "SIGTERM"; }

// Makes SIGINT and SIGTERM the runner's own, first thing in main, before any thread starts,
// so that every thread (spdlog's, the metrics server's, a plugin's, the executor's) inherits
// them blocked and only SignalWatcher takes them. Blocked first, then reset to their default
// action: a runner started in the background by a shell (`sh -c 'kestrel run g.json &'`)
// inherits SIGINT ignored, and an ignored signal that comes before it is blocked (while the
// plugins load, say) is discarded; POSIX leaves open whether a blocked ignored one is kept.
void own_stop_signals() {
  sigset_t set = stop_signals();
  pthread_sigmask(SIG_BLOCK, &set, nullptr);
  struct sigaction dfl {};
  dfl.sa_handler = SIG_DFL;
  sigemptyset(&dfl.sa_mask);
  sigaction(SIGINT, &dfl, nullptr);
  sigaction(SIGTERM, &dfl, nullptr);
}

// Takes the stop signals on its own thread. While the graph loads, a signal ends the runner
// at once (nothing has run, nothing is to be written). Once a pipeline is attached, the first
// signal asks it to stop and drain, the second to stop at once (request_abort); the run then
// ends as usual, with its summary and outputs. After detach, signals are taken and ignored:
// the outputs are being written (SIGKILL still ends the process). The thread sleeps until a
// signal comes, with no periodic wake: the destructor ends it with a SIGTERM of its own, sent
// to that thread alone (which blocks it, as every thread of `run` does).
class SignalWatcher {
 public:
  // With the stop signals not blocked (own_stop_signals not called) there is nothing to
  // take: they keep their default action, and no thread is started.
  SignalWatcher() {
    sigset_t mask;
    pthread_sigmask(SIG_BLOCK, nullptr, &mask);
    if (sigismember(&mask, SIGINT) == 1 && sigismember(&mask, SIGTERM) == 1) {
      thread_ = std::thread([this] { loop(); });
      pthread_setname_np(thread_.native_handle(), "kestrel-signals");
    }
  }
  ~SignalWatcher() {
    if (!thread_.joinable()) return;
    done_ = true;
    pthread_kill(thread_.native_handle(), SIGTERM);
    thread_.join();
  }
  void attach(kestrel::Pipeline& p) {
    std::lock_guard lock(mu_);
    pipeline_ = &p;
  }
  void detach() {
    std::lock_guard lock(mu_);
    pipeline_ = nullptr;
    detached_ = true;
  }
  // The signal that stopped the run at once; 0 if none did.
  int abort_signal() const {
    std::lock_guard lock(mu_);
    return abort_signal_;
  }

 private:
  void loop() {
    const sigset_t set = stop_signals();
    for (;;) {
      const int sig = sigwaitinfo(&set, nullptr);
      if (sig < 0) continue;  // EINTR: a stop of the process under a debugger, say
      // Once the destructor has begun, any signal ends the loop: its own, or one that came
      // just before it (the run is over; after detach take() ignores signals anyway).
      if (done_.load()) return;
      take(sig);
    }
  }
  void take(int sig) {
    std::lock_guard lock(mu_);
    if (detached_) return;
    if (!pipeline_) {
      spdlog::warn("{} received before the run started: exiting", signal_name(sig));
      spdlog::default_logger()->flush();
      std::_Exit(128 + sig);
    }
    if (++count_ == 1) {
      spdlog::info("{} received: stopping sources and draining (a second signal stops at once)",
                   signal_name(sig));
      pipeline_->request_stop();
    } else if (count_ == 2) {
      spdlog::warn("{} received again: stopping at once, queued packets are discarded",
                   signal_name(sig));
      abort_signal_ = sig;
      pipeline_->request_abort();
    } else {
      // A node stuck inside one call (or a long stop) does not see the abort: a third
      // signal ends the process, as an operator pressing Ctrl-C three times expects.
      std::fprintf(stderr, "kestrel: %s received a third time: exiting now\n", signal_name(sig));
      std::_Exit(128 + sig);
    }
  }

  mutable std::mutex mu_;
  kestrel::Pipeline* pipeline_ = nullptr;
  bool detached_ = false;
  int count_ = 0, abort_signal_ = 0;
  std::atomic<bool> done_{false};
  std::thread thread_;  // last: started once the members above exist
};

// An output file of `run` and the flag that named it.
struct Output {
  const char* flag;
  std::filesystem::path path;
};

// Before anything loads: creates the folder of each output, as the node writers do, and
// checks that a file can be made beside each target (write_file writes a temporary file
// there and renames it). A path that fails is a usage error naming the flag and the path.
void check_outputs(const std::vector<Output>& outputs) {
  namespace fs = std::filesystem;
  auto fail = [](const Output& o, const std::string& why) {
    throw kestrel::Error(kestrel::ErrorCode::kUsage,
                         std::string(o.flag) + ": cannot write '" + o.path.string() + "': " + why);
  };
  for (std::size_t i = 0; i < outputs.size(); ++i) {
    const Output& o = outputs[i];
    fs::path abs = fs::absolute(o.path).lexically_normal();
    for (std::size_t k = 0; k < i; ++k) {
      if (fs::absolute(outputs[k].path).lexically_normal() == abs) {
        fail(o, std::string("also named by ") + outputs[k].flag);
      }
    }
    if (!abs.has_filename()) fail(o, "not a file name");
    std::error_code ec;
    fs::create_directories(abs.parent_path(), ec);
    if (ec) fail(o, "cannot create folder '" + abs.parent_path().string() + "': " + ec.message());
    if (fs::is_directory(abs, ec)) fail(o, "it is a folder");
    fs::path probe = abs;
    probe += ".probe." + std::to_string(getpid());
    int fd = ::open(probe.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
    if (fd < 0) fail(o, std::strerror(errno));
    ::close(fd);
    ::unlink(probe.c_str());
  }
}

int cmd_run(const Args& a) {
  if (a.positional.size() != 1) throw UsageError("run takes exactly one GRAPH");
  std::vector<Output> outputs;
  if (a.report) outputs.push_back({"--report", *a.report});
  if (a.trace) outputs.push_back({"--trace", *a.trace});
  if (a.html) outputs.push_back({"--html", *a.html});
  check_outputs(outputs);

  // Declared before the pipeline, so that the watcher's thread is joined, and no signal can
  // reach the pipeline, before the pipeline goes.
  std::unique_ptr<kestrel::Pipeline> pipeline;
  SignalWatcher signals;
  auto registry = load_registry(a);
  pipeline = kestrel::Pipeline::from_decl(parse_graph(a.positional[0], a), registry);
  kestrel::RunOptions opts;
  opts.executor = a.executor;
  opts.frames = a.frames;
  opts.duration_s = a.duration;
  opts.stats_interval_s = a.stats_interval;
  opts.accounting = a.accounting;
  opts.trace = a.trace.has_value();

  std::unique_ptr<kestrel::MetricsServer> metrics;
  if (a.metrics) {
    metrics = std::make_unique<kestrel::MetricsServer>(*pipeline, *a.metrics);
    spdlog::info("metrics at http://{}:{}/metrics", metrics->host(), metrics->port());
  }
  std::unique_ptr<kestrel::ControlServer> control;
  if (a.control) {
    control = std::make_unique<kestrel::ControlServer>(*pipeline, *a.control);
    spdlog::info("live params at http://{}:{}/params", control->host(), control->port());
  }

  signals.attach(*pipeline);
  kestrel::RunResult r;
  try {
    r = pipeline->run(opts);
  } catch (...) {
    signals.detach();
    throw;
  }
  signals.detach();
  print_summary(r);

  // Each output on its own: one that fails is reported and the others are still written.
  bool outputs_ok = true;
  auto write = [&](const Output& o, const std::function<std::string()>& content) {
    try {
      kestrel::write_file(o.path, content());
    } catch (const std::exception& e) {
      std::fprintf(stderr, "kestrel: %s: %s\n", o.flag, e.what());
      outputs_ok = false;
    }
  };
  std::optional<nlohmann::json> report;
  auto report_of = [&]() -> const nlohmann::json& {
    if (!report) report = kestrel::report_json(r, pipeline->decl());
    return *report;
  };
  auto dump = [](const nlohmann::json& j, int indent) {
    return j.dump(indent, ' ', false, nlohmann::json::error_handler_t::replace) + "\n";
  };
  const std::map<std::string, std::function<std::string()>> content = {
      {"--report", [&] { return dump(report_of(), 1); }},
      {"--trace", [&] { return dump(r.trace, -1); }},
      {"--html", [&] { return kestrel::report_html(report_of()); }}};
  for (const Output& o : outputs) write(o, content.at(o.flag));
  if (!r.ok) {
    std::fprintf(stderr, "kestrel: run failed: %s\n", r.error.c_str());
    return kRunFailed;
  }
  if (!outputs_ok) return kRunFailed;
  if (int sig = signals.abort_signal()) return 128 + sig;
  return kOk;
}

int cmd_report(const Args& a) {
  if (a.positional.size() != 1 || !a.html)
    throw UsageError("report takes RUN.json and --html OUT.html");
  std::ifstream in(a.positional[0]);
  if (!in) throw kestrel::Error(kestrel::ErrorCode::kIo, "cannot read '" + a.positional[0] + "'");
  nlohmann::json report = nlohmann::json::parse(in, nullptr, false);
  if (report.is_discarded() || !report.contains("nodes") || !report.contains("series")) {
    throw kestrel::Error(
        kestrel::ErrorCode::kIo,
        "'" + a.positional[0] + "' is not a Kestrel run report (kestrel run --report)");
  }
  kestrel::write_file(*a.html, kestrel::report_html(report));
  return kOk;
}

int cmd_new_plugin(const Args& a) {
  if (a.positional.size() != 1 || !a.dir) throw UsageError("new-plugin takes NAME and --dir PATH");
  for (const auto& f : kestrel::write_plugin_skeleton(a.positional[0], *a.dir)) {
    std::printf("wrote %s\n", f.string().c_str());
  }
  return kOk;
}

int cmd_validate(const Args& a) {
  if (a.positional.empty()) throw UsageError("validate takes one or more GRAPH files");
  // Plugins are loaded once the first file parses: a malformed file is reported without
  // loading every plugin's libraries.
  decltype(load_registry(a)) registry;
  int status = kOk;
  for (const auto& file : a.positional) {
    try {
      kestrel::GraphDecl g = parse_graph(file, a);
      if (!registry) registry = load_registry(a);
      kestrel::validate(g, *registry);
      std::printf("%s: ok (%zu nodes)\n", file.c_str(), g.nodes.size());
    } catch (const kestrel::Error& e) {
      std::fprintf(stderr, "%s\n", e.what());
      status = kBadInput;
    }
  }
  return status;
}

int cmd_plugins(const Args& a) {
  auto registry = load_registry(a);
  nlohmann::json all = kestrel::describe_plugins(*registry);
  if (a.json) {
    std::printf("%s\n", all.dump(2).c_str());
    return kOk;
  }
  // Without names: one line per node type, so that the list fits a terminal (and `head`).
  if (a.positional.empty()) {
    int width = 4;
    for (const auto& t : all) width = std::max(width, int(t["name"].get<std::string>().size()));
    for (const auto& t : all) {
      std::string doc = t["doc"].get<std::string>();
      doc = doc.substr(0, doc.find('\n'));
      std::string plugin =
          t["plugin"].get<std::string>() + " " + t["plugin_version"].get<std::string>();
      std::printf("%-*s  %-24s %s\n", width, t["name"].get<std::string>().c_str(), plugin.c_str(),
                  doc.c_str());
    }
    std::printf("\n%zu node types; `kestrel plugins TYPE...` shows their ports and params.\n",
                all.size());
    return kOk;
  }
  nlohmann::json chosen = nlohmann::json::array();
  std::vector<std::string> names;
  for (const auto& t : all) names.push_back(t["name"].get<std::string>());
  for (const auto& want : a.positional) {
    auto it = std::find(names.begin(), names.end(), want);
    if (it == names.end()) {
      std::string near = kestrel::nearest(want, names);
      throw UsageError("no node type '" + want + "'" +
                       (near.empty() ? "" : " (did you mean '" + near + "'?)") +
                       registry->failures_note());
    }
    chosen.push_back(all[std::size_t(it - names.begin())]);
  }
  for (const auto& t : chosen) {
    std::printf("%s  (plugin %s %s, %s)\n", t["name"].get<std::string>().c_str(),
                t["plugin"].get<std::string>().c_str(),
                t["plugin_version"].get<std::string>().c_str(),
                t["file"].get<std::string>().c_str());
    std::printf("  %s\n", t["doc"].get<std::string>().c_str());
    if (t.value("reentrant", false))
      std::printf("  reentrant: the pool executor may run two of its calls at once\n");
    // A port's caps in a few words: "[mono8, bgr8; 176x144]", "[as image; mono8]".
    auto caps = [](const nlohmann::json& p) {
      std::vector<std::string> parts;
      if (p.contains("follows")) {
        parts.push_back("as " + p["follows"].get<std::string>() +
                        (p.value("resized", false) ? ", not its size" : ""));
      }
      auto field = [&](const char* key, const char* what) {
        if (!p.contains(key)) return;
        const auto& v = p[key];
        if (v.is_string()) {
          parts.push_back(std::string(what) + " from params");
        } else if (v.is_array() && std::string(key) == "size") {
          parts.push_back(v[0].dump() + "x" + v[1].dump());
        } else if (v.is_array()) {
          std::string e;
          for (const auto& x : v) e += (e.empty() ? "" : "|") + x.get<std::string>();
          parts.push_back(e);
        } else {
          parts.push_back(v.dump() + " values");
        }
      };
      field("encodings", "encoding");
      field("size", "size");
      field("length", "length");
      std::string s;
      for (const auto& x : parts) s += (s.empty() ? "" : "; ") + x;
      return s.empty() ? s : " [" + s + "]";
    };
    for (const auto& p : t["inputs"]) {
      std::printf("  in  %-12s %-12s%s%s%s %s\n", p["name"].get<std::string>().c_str(),
                  p["type"].get<std::string>().c_str(),
                  p["optional"].get<bool>() ? " optional" : "",
                  p["sync"] == "latest" ? " latest" : "", caps(p).c_str(),
                  p["doc"].get<std::string>().c_str());
    }
    for (const auto& p : t["outputs"]) {
      std::printf("  out %-12s %-12s%s %s\n", p["name"].get<std::string>().c_str(),
                  p["type"].get<std::string>().c_str(), caps(p).c_str(),
                  p["doc"].get<std::string>().c_str());
    }
    for (const auto& p : t["params"]) {
      std::string range;
      if (p.contains("min") || p.contains("max")) {
        range = " in [" + (p.contains("min") ? p["min"].dump() : "-inf") + ", " +
                (p.contains("max") ? p["max"].dump() : "inf") + "]";
      }
      if (p.contains("choices")) range += " one of " + p["choices"].dump();
      if (p.contains("exists")) range += " (an existing " + p["exists"].get<std::string>() + ")";
      std::string value = p.contains("default") ? "= " + p["default"].dump() : "required";
      if (p.value("live", false)) range += " live";
      std::printf("  param %-12s %s %s%s  %s\n", p["name"].get<std::string>().c_str(),
                  p["type"].get<std::string>().c_str(), value.c_str(), range.c_str(),
                  p["doc"].get<std::string>().c_str());
    }
    for (const auto& r : t["rules"]) std::printf("  rule  %s\n", r.get<std::string>().c_str());
    std::printf("\n");
  }
  return kOk;
}

int cmd_schema(const Args& a) {
  auto registry = load_registry(a);
  std::printf("%s\n", kestrel::graph_schema(*registry).dump(2).c_str());
  return kOk;
}

int cmd_dot(const Args& a) {
  if (a.positional.size() != 1) throw UsageError("dot takes exactly one GRAPH");
  auto registry = load_registry(a);
  kestrel::GraphDecl g = parse_graph(a.positional[0], a);
  kestrel::validate(g, *registry);
  std::printf("%s", kestrel::to_dot(g, *registry).c_str());
  return kOk;
}

}  // namespace

int main(int argc, char** argv) {
  // Before anything else, and before any thread exists: see own_stop_signals.
  if (argc >= 2 && std::strcmp(argv[1], "run") == 0) own_stop_signals();
  Args args;
  try {
    args = parse_args(argc, argv);
    if (args.command == "help" || args.command == "--help" || args.command == "-h") {
      std::printf("%s", kUsage);
      return kOk;
    }
    if (args.command == "--version") {
      std::printf("kestrel %s (plugin ABI %u)\n", kestrel::kVersion, kestrel::kAbiVersion);
      return kOk;
    }
    auto help = kCommandHelp.find(args.command);
    if (help == kCommandHelp.end()) throw UsageError("unknown command '" + args.command + "'");
    if (args.help) {
      std::printf("%s", help->second.c_str());
      return kOk;
    }
    setup_logging(args);
    if (args.command == "run") return cmd_run(args);
    if (args.command == "validate") return cmd_validate(args);
    if (args.command == "plugins") return cmd_plugins(args);
    if (args.command == "schema") return cmd_schema(args);
    if (args.command == "dot") return cmd_dot(args);
    if (args.command == "report") return cmd_report(args);
    if (args.command == "new-plugin") return cmd_new_plugin(args);
  } catch (const UsageError& e) {
    std::fprintf(stderr, "kestrel: %s\n\n%s", e.what(), kUsage);
    return kBadInput;
  } catch (const kestrel::Error& e) {
    bool bad_input =
        e.code() != kestrel::ErrorCode::kNode && e.code() != kestrel::ErrorCode::kInternal;
    std::fprintf(stderr, "kestrel: %s\n", e.what());
    return bad_input ? kBadInput : kRunFailed;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "kestrel: internal error: %s\n", e.what());
    return kRunFailed;
  }
  return kBadInput;
}
