// Helpers shared by the unit tests.
#pragma once

#include <gmock/gmock.h>

#include <filesystem>
#include <kestrel/graph.hpp>
#include <kestrel/pipeline.hpp>
#include <kestrel/registry.hpp>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

namespace kestrel::test {

/// The registry over the build tree's plugins (test nodes included), loaded once.
std::shared_ptr<const Registry> registry();

/// Parses `text` as if it were the file `file` in tests/graphs.
GraphDecl parse(const std::string& text, const std::string& file = "g.json");

/// Loads a pipeline from graph text.
std::unique_ptr<Pipeline> load(const std::string& text, const std::vector<std::string>& sets = {});

/// The message of the GraphError (or Error) that validating `text` throws; "" if none.
std::string graph_error(const std::string& text, const std::vector<std::string>& sets = {});

/// Collects what a tap sees, safely from any thread.
struct Collector {
  std::mutex mu;
  std::vector<Packet> packets;
  TapFn fn() {
    return [this](const Packet& p) {
      std::lock_guard lock(mu);
      packets.push_back(p);
    };
  }
  std::vector<std::uint64_t> seqs();
};

/// Runs a command line, returns its exit status and what it printed on stdout and stderr.
struct Command {
  int status = -1;
  std::string out;
};
Command run_command(const std::string& command_line);

/// An empty folder under the system's temporary folder, for one test's files:
/// kestrel_test_<name>_<process id>. The test program removes the folders it made that are
/// still there when it exits, unless a test failed or KESTREL_KEEP_SCRATCH is set and not 0
/// (it then prints where they are).
std::filesystem::path scratch_dir(const std::string& name);

/// Runs the shipped graph `graph` (a file name in the source tree's graphs/) with `sets`
/// (`--set` overrides), the test failing if the run does; the metrics of node `node` (null
/// when there is no such node).
nlohmann::json run_graph(const std::string& graph, const std::vector<std::string>& sets,
                         const std::string& node);
/// The same run; the metrics of every node, by node id.
nlohmann::json run_graph(const std::string& graph, const std::vector<std::string>& sets);

/// The message a node of `type` refuses `params` with (its checks, rules and configure), or
/// "" when it takes them.
std::string param_error(const std::string& type, const nlohmann::json& params);

}  // namespace kestrel::test
