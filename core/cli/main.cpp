// The `kestrel` runner: parse arguments, call the core API, print.
#include <signal.h>
#include <spdlog/sinks/basic_file_sink.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <atomic>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <kestrel/graph.hpp>
#include <kestrel/metrics_server.hpp>
#include <kestrel/pipeline.hpp>
#include <kestrel/registry.hpp>
#include <kestrel/report.hpp>
#include <kestrel/skeleton.hpp>
#include <map>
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
  --log-file PATH     also write the log to PATH

Exit status: 0 ok, 1 the run failed (a node threw, start failed), 2 bad usage or invalid graph.
`kestrel <command> --help` describes one command.
)";

const std::map<std::string, std::string> kCommandHelp = {
    {"run", R"(usage: kestrel run GRAPH [options]
  --set NODE.PARAM=VALUE   override a param (VALUE is JSON, else a string); repeatable
  --frames N               stop each source after N ticks
  --duration SECONDS       stop sources after this long
  --executor KIND          sequential or pipelined (overrides the graph file)
  --stats-interval SECONDS time-series sample and log line period (default 5; 0: none)
  --report FILE            write the run report (schemas/report.schema.json)
  --trace FILE             write every node call as a Chrome trace (opens in Perfetto)
  --html FILE              write a self-contained HTML page with plots over time
  --metrics [HOST:]PORT    serve Prometheus metrics at /metrics (loopback unless HOST given)
  --no-accounting          skip per-node CPU, memory and latency (for overhead benchmarks)
  --plugin-path DIR, --log-level LEVEL, --log-file PATH
Prints a per-node summary at the end. SIGINT or SIGTERM stops the sources; queued packets
drain and every node is closed. Exit status: 0 ok, 1 run failed, 2 invalid graph or usage.
)"},
    {"validate", R"(usage: kestrel validate GRAPH... [--set NODE.PARAM=VALUE]... [--plugin-path DIR]
Checks each graph file (JSON, node types, ports, port types, params, wiring, cycles) without
constructing any node. Prints "GRAPH: ok" or every problem with file:line:col and JSON path.
Exit status: 0 all valid, 2 any invalid.
)"},
    {"plugins", R"(usage: kestrel plugins [--json] [--plugin-path DIR]
Lists every node type found: plugin file, doc, ports with types, params with type, default,
range and doc. --json prints the same as JSON.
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
  std::optional<std::string> executor, log_file, report, trace, html, metrics, dir;
  double stats_interval = 5;
  bool accounting = true;
  std::string log_level = "info";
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

double parse_seconds(const std::string& flag, const std::string& v) {
  try {
    std::size_t used = 0;
    double d = std::stod(v, &used);
    if (used == v.size() && d > 0) return d;
  } catch (const std::exception&) {
  }
  throw UsageError(flag + " expects a positive number of seconds, got '" + v + "'");
}

// Options that take one string value, stored as given.
const std::map<std::string, std::optional<std::string> Args::*> kStringFlags = {
    {"--executor", &Args::executor},
    {"--log-file", &Args::log_file},
    {"--report", &Args::report},
    {"--trace", &Args::trace},
    {"--html", &Args::html},
    {"--metrics", &Args::metrics},
    {"--dir", &Args::dir}};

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
      a.log_level = value();
    else if (s == "--json")
      a.json = true;
    else if (s == "--no-accounting")
      a.accounting = false;
    else if (s == "--stats-interval") {
      std::string v = value();
      a.stats_interval = v == "0" ? 0 : parse_seconds(s, v);
    } else if (s.rfind("--", 0) == 0)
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
  const auto& p = r.process;
  std::printf("process: cpu %.1f%% of a core, fps %.1f", p.cpu_share * 100, p.achieved_fps);
  if (p.target_fps > 0) std::printf(" (target %g)", p.target_fps);
  std::printf(", rss %.1f MB (peak %.1f MB)\n", double(p.rss_bytes) / 1e6,
              double(p.peak_rss_bytes) / 1e6);
  std::printf("executor %s, wall %.3f s%s\n", r.executor.c_str(), double(r.wall_ns) / 1e9,
              r.stopped ? ", stopped by signal" : "");
}

int cmd_run(const Args& a) {
  if (a.positional.size() != 1) throw UsageError("run takes exactly one GRAPH");
  auto registry = load_registry(a);
  auto pipeline = kestrel::Pipeline::load(a.positional[0], registry, a.sets);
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

  // Signals are taken by one watcher thread (blocked everywhere else), which asks the
  // pipeline to stop: the run drains and the summary is still printed.
  sigset_t set;
  sigemptyset(&set);
  sigaddset(&set, SIGINT);
  sigaddset(&set, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &set, nullptr);
  std::atomic<bool> done{false};
  std::thread watcher([&] {
    timespec slice{0, 100 * 1000 * 1000};
    while (!done.load()) {
      int sig = sigtimedwait(&set, nullptr, &slice);
      if (sig == SIGINT || sig == SIGTERM) {
        spdlog::info("{} received: stopping sources and draining", strsignal(sig));
        pipeline->request_stop();
      }
    }
  });
  kestrel::RunResult r;
  try {
    r = pipeline->run(opts);
  } catch (...) {
    done = true;
    watcher.join();
    throw;
  }
  done = true;
  watcher.join();
  print_summary(r);
  if (a.report || a.html) {
    nlohmann::json report = kestrel::report_json(r, pipeline->decl());
    if (a.report)
      kestrel::write_file(
          *a.report, report.dump(1, ' ', false, nlohmann::json::error_handler_t::replace) + "\n");
    if (a.html) kestrel::write_file(*a.html, kestrel::report_html(report));
  }
  if (a.trace)
    kestrel::write_file(
        *a.trace, r.trace.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace) + "\n");
  if (!r.ok) {
    std::fprintf(stderr, "kestrel: run failed: %s\n", r.error.c_str());
    return kRunFailed;
  }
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
      kestrel::GraphDecl g = kestrel::parse_graph_file(file);
      kestrel::apply_sets(g, a.sets);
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
  for (const auto& t : all) {
    std::printf("%s  (plugin %s %s, %s)\n", t["name"].get<std::string>().c_str(),
                t["plugin"].get<std::string>().c_str(),
                t["plugin_version"].get<std::string>().c_str(),
                t["file"].get<std::string>().c_str());
    std::printf("  %s\n", t["doc"].get<std::string>().c_str());
    for (const auto& p : t["inputs"]) {
      std::printf("  in  %-12s %-12s%s%s %s\n", p["name"].get<std::string>().c_str(),
                  p["type"].get<std::string>().c_str(),
                  p["optional"].get<bool>() ? " optional" : "",
                  p["sync"] == "latest" ? " latest" : "", p["doc"].get<std::string>().c_str());
    }
    for (const auto& p : t["outputs"]) {
      std::printf("  out %-12s %-12s %s\n", p["name"].get<std::string>().c_str(),
                  p["type"].get<std::string>().c_str(), p["doc"].get<std::string>().c_str());
    }
    for (const auto& p : t["params"]) {
      std::string range;
      if (p.contains("min") || p.contains("max")) {
        range = " in [" + (p.contains("min") ? p["min"].dump() : "-inf") + ", " +
                (p.contains("max") ? p["max"].dump() : "inf") + "]";
      }
      if (p.contains("choices")) range += " one of " + p["choices"].dump();
      std::printf("  param %-12s %s = %s%s  %s\n", p["name"].get<std::string>().c_str(),
                  p["type"].get<std::string>().c_str(), p["default"].dump().c_str(), range.c_str(),
                  p["doc"].get<std::string>().c_str());
    }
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
  kestrel::GraphDecl g = kestrel::parse_graph_file(a.positional[0]);
  kestrel::apply_sets(g, a.sets);
  kestrel::validate(g, *registry);
  std::printf("%s", kestrel::to_dot(g, *registry).c_str());
  return kOk;
}

}  // namespace

int main(int argc, char** argv) {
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
