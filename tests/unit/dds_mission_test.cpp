// The cap mission split over DDS: graphs/cap_drone.json and graphs/cap_ground.json as two
// kestrel processes, the loop closed across them.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

#include "test_util.hpp"

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

const std::string kRunner = KESTREL_RUNNER;
const std::string kGraphs = std::string(KESTREL_SOURCE_DIR) + "/graphs/";

// Sets the domain of every DDS node of both graphs: a test's own, apart from others running.
std::string domain_sets(int domain, const std::vector<std::string>& nodes) {
  std::string s;
  for (const auto& n : nodes) s += " --set " + n + ".domain=" + std::to_string(domain);
  return s;
}

struct SplitRun {
  int drone_status = -1, ground_status = -1;
  json drone, ground;
  std::string out;
};

// Runs the ground and the drone side by side, each command line prefixed by its own
// `drone_prefix` / `ground_prefix` (a network namespace, an environment); `ground_first`
// picks which is started first. Neither waits for the other: the drone's first frame waits
// for the ground's subscription, and the ground ends when the drone's topics end.
SplitRun run_split(const fs::path& dir, int domain, int frames, bool ground_first,
                   const std::string& drone_prefix = "", const std::string& ground_prefix = "",
                   const std::string& extra_sets = "") {
  const std::string drone =
      drone_prefix + " " + kRunner + " run " + kGraphs + "cap_drone.json --set camera.count=" +
      std::to_string(frames) + domain_sets(domain, {"mask_out", "truth_out", "commands"}) +
      extra_sets + " --report " + (dir / "drone.json").string() + " > " +
      (dir / "drone.log").string() + " 2>&1";
  const std::string ground =
      ground_prefix + " " + kRunner + " run " + kGraphs + "cap_ground.json" +
      domain_sets(domain, {"mask", "truth", "cmd_out"}) + " --report " +
      (dir / "ground.json").string() + " > " + (dir / "ground.log").string() + " 2>&1";
  const std::string& first = ground_first ? ground : drone;
  const std::string& second = ground_first ? drone : ground;
  const std::string first_status = (dir / "first.status").string();
  const std::string second_status = (dir / "second.status").string();
  auto c = kestrel::test::run_command("sh -c '" + first + " & p=$!; " + second + "; echo $? > " +
                                      second_status + "; wait $p; echo $? > " + first_status +
                                      "'");
  SplitRun r;
  r.out = c.out;
  auto status = [](const std::string& f) {
    int v = -1;
    std::ifstream(f) >> v;
    return v;
  };
  r.ground_status = status(ground_first ? first_status : second_status);
  r.drone_status = status(ground_first ? second_status : first_status);
  auto read = [](const fs::path& p) {
    std::ifstream in(p);
    return in ? json::parse(in, nullptr, false) : json();
  };
  r.drone = read(dir / "drone.json");
  r.ground = read(dir / "ground.json");
  return r;
}

std::string logs(const fs::path& dir) {
  std::string s;
  for (const char* f : {"drone.log", "ground.log"}) {
    std::ifstream in(dir / f);
    s += std::string("--- ") + f + "\n" +
         std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
  }
  return s;
}

TEST(DdsSplitMission, TheCapStaysInViewWithTheLoopClosedAcrossTwoProcesses) {
  fs::path dir = kestrel::test::scratch_dir("dds_split_" + std::to_string(getpid()));
  for (bool ground_first : {true, false}) {
    SplitRun r = run_split(dir, 110 + ground_first, 240, ground_first);
    ASSERT_EQ(r.drone_status, 0) << r.out << logs(dir);
    ASSERT_EQ(r.ground_status, 0) << r.out << logs(dir);
    const json& score = r.ground["nodes"]["score"]["metrics"];
    EXPECT_EQ(score["frames"], 240) << logs(dir);
    EXPECT_GE(score["in_view_fraction"].get<double>(), 0.95) << logs(dir);
    // Every frame went out, came in, and its command came back.
    const json& mask_out = r.drone["nodes"]["mask_out"]["metrics"];
    const json& mask = r.ground["nodes"]["mask"]["metrics"];
    EXPECT_EQ(mask_out["samples"], 240);
    EXPECT_EQ(mask["samples"], 240);
    EXPECT_EQ(mask["lost"], 0);
    EXPECT_EQ(mask["bad"], 0);
    EXPECT_EQ(mask["bytes"], mask_out["bytes"]);
    EXPECT_EQ(r.ground["nodes"]["cmd_out"]["metrics"]["samples"], 240);
    EXPECT_EQ(r.drone["nodes"]["commands"]["metrics"]["samples"], 240);
    // The ground's latencies start at the drone's camera: above its own nodes' time, and
    // the command's round trip above the ground's.
    const double ground_ms = r.ground["nodes"]["score"]["latency_ns"]["p50"].get<double>() / 1e6;
    const double trip_ms = r.drone["nodes"]["commands"]["latency_ns"]["p50"].get<double>() / 1e6;
    const double mask_ms = r.ground["nodes"]["mask"]["latency_ns"]["p50"].get<double>() / 1e6;
    EXPECT_GT(mask_ms, 0.0);
    EXPECT_GT(ground_ms, mask_ms);
    EXPECT_GT(trip_ms, mask_ms);
    EXPECT_LT(trip_ms, 1000.0);
  }
}

}  // namespace
