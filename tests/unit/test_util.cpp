#include "test_util.hpp"

#include <kestrel/testing.hpp>

#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstdlib>
#include <mutex>
#include <string_view>
#include <vector>

namespace kestrel::test {

std::shared_ptr<const Registry> registry() {
  static std::shared_ptr<const Registry> r = [] {
    auto reg = std::make_shared<Registry>();
    reg->load(Registry::search_dirs({}));
    return reg;
  }();
  return r;
}

GraphDecl parse(const std::string& text, const std::string& file) {
  return parse_graph_text(text, file, std::string(KESTREL_SOURCE_DIR "/tests/graphs"));
}

std::unique_ptr<Pipeline> load(const std::string& text, const std::vector<std::string>& sets) {
  return Pipeline::from_decl(parse(text), registry(), sets);
}

std::string graph_error(const std::string& text, const std::vector<std::string>& sets) {
  try {
    GraphDecl g = parse(text);
    apply_sets(g, sets);
    validate(g, *registry());
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

std::vector<std::uint64_t> Collector::seqs() {
  std::lock_guard lock(mu);
  std::vector<std::uint64_t> s;
  for (const auto& p : packets) s.push_back(p.header.seq);
  return s;
}

Command run_command(const std::string& command_line) {
  Command c;
  FILE* f = popen((command_line + " 2>&1").c_str(), "r");
  if (!f) return c;
  char buf[4096];
  std::size_t n;
  while ((n = fread(buf, 1, sizeof buf, f)) > 0) c.out.append(buf, n);
  int st = pclose(f);
  c.status = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  return c;
}

namespace {

// The scratch folders this test program made, removed when it exits.
struct Scratch {
  std::mutex mu;
  std::vector<std::filesystem::path> dirs;
  pid_t owner = 0;  // the process that made them
};
Scratch& scratch() {
  static Scratch* s = new Scratch;  // never destroyed: the exit handler reads it last
  return *s;
}
void remove_scratch() {
  Scratch& s = scratch();
  std::lock_guard lock(s.mu);
  // A death test's child exits through here too: the folders are its parent's, in use.
  if (getpid() != s.owner) return;
  const char* keep_env = std::getenv("KESTREL_KEEP_SCRATCH");
  const bool keep = ::testing::UnitTest::GetInstance()->Failed() ||
                    (keep_env && *keep_env && std::string_view(keep_env) != "0");
  for (const auto& d : s.dirs) {
    std::error_code ec;
    if (!std::filesystem::exists(d, ec)) continue;  // the test removed it itself
    if (keep) {
      std::fprintf(stderr, "scratch folder kept: %s\n", d.c_str());
    } else {
      std::filesystem::remove_all(d, ec);
    }
  }
}

}  // namespace

std::filesystem::path scratch_dir(const std::string& name) {
  // The process id keeps apart the same test run twice at once (the plain and sanitizer
  // trees side by side, or a death test's child that runs the test again).
  auto d = std::filesystem::temp_directory_path() /
           ("kestrel_test_" + name + "_" + std::to_string(getpid()));
  std::filesystem::remove_all(d);
  std::filesystem::create_directories(d);
  Scratch& s = scratch();
  std::lock_guard lock(s.mu);
  if (s.owner != getpid()) {  // the first in this process
    s.owner = getpid();
    s.dirs.clear();
    std::atexit(remove_scratch);
  }
  s.dirs.push_back(d);
  return d;
}

std::string param_error(const std::string& type, const nlohmann::json& params) {
  try {
    kestrel::testing::Harness h(type, params);
  } catch (const kestrel::Error& e) {
    return e.what();
  }
  return "";
}

nlohmann::json run_graph(const std::string& graph, const std::vector<std::string>& sets) {
  auto p = Pipeline::load(std::filesystem::path(KESTREL_SOURCE_DIR) / "graphs" / graph,
                          registry(), sets);
  RunOptions o;
  o.stats_interval_s = 0;
  auto r = p->run(o);
  EXPECT_TRUE(r.ok) << graph << ": " << r.error;
  nlohmann::json all = nlohmann::json::object();
  for (const NodeStats& n : r.nodes) all[n.id] = n.metrics;
  return all;
}

nlohmann::json run_graph(const std::string& graph, const std::vector<std::string>& sets,
                         const std::string& node) {
  nlohmann::json all = run_graph(graph, sets);
  return all.contains(node) ? all[node] : nlohmann::json();
}

}  // namespace kestrel::test
