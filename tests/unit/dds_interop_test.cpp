// The wire is the contract: an eProsima Fast DDS peer (tests/interop/fastdds_peer.cpp, types by
// fastddsgen from the same IDL) reads Kestrel's sensor_msgs/msg/Image and writes
// geometry_msgs/msg/Twist that Kestrel reads; every field is checked both ways.
#include <gtest/gtest.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>
#include <vector>

#include "test_util.hpp"

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

std::vector<json> json_lines(const fs::path& p) {
  std::vector<json> out;
  std::ifstream in(p);
  for (std::string line; std::getline(in, line);) {
    auto j = json::parse(line, nullptr, false);
    if (!j.is_discarded()) out.push_back(j);
  }
  return out;
}

std::string text(const fs::path& p) {
  std::ifstream in(p);
  return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
}

// test_pattern's gradient, frame n: (x + y + n) mod 256, and its FNV-1a as the peer prints it.
std::string gradient_fnv1a(int width, int height, int n) {
  std::uint64_t h = 1469598103934665603ull;
  for (int y = 0; y < height; ++y)
    for (int x = 0; x < width; ++x) h = (h ^ std::uint8_t((x + y + n) % 256)) * 1099511628211ull;
  char buf[17];
  std::snprintf(buf, sizeof buf, "%016llx", static_cast<unsigned long long>(h));
  return buf;
}

TEST(DdsInterop, AFastDdsPeerReadsKestrelsImagesAndKestrelReadsItsTwists) {
  fs::path dir = kestrel::test::scratch_dir("dds_interop");
  const int domain = 75;  // below the ephemeral ports: see dds_test.cpp
  const int frames = 5, twists = 5;
  json graph = {
      {"name", "interop"},
      {"executor", {{"kind", "pipelined"}}},
      {"nodes",
       {{{"id", "pattern"},
         {"type", "test_pattern"},
         {"params", {{"width", 176}, {"height", 144}, {"count", frames}}}},
        {{"id", "pub"},
         {"type", "dds_publish"},
         {"inputs", {{"image", "pattern.image"}}},
         {"params",
          {{"topic", "interop/image"},
           {"domain", domain},
           {"frame_id", "bottom_camera"},
           {"wait_readers", 1}}}},
        {{"id", "cmd"},
         {"type", "dds_subscribe"},
         {"params",
          {{"topic", "interop/cmd_vel"},
           {"message", "geometry_msgs/msg/Twist"},
           {"domain", domain},
           {"count", twists}}}},
        {{"id", "out"},
         {"type", "jsonl"},
         {"inputs", {{"in", "cmd.velocity"}}},
         {"params", {{"file", (dir / "twists.jsonl").string()}}}}}}};
  std::ofstream(dir / "interop.json") << graph.dump(2);
  const auto before = std::chrono::system_clock::now();
  // Each process ends within two minutes, whatever the other does.
  const std::string peer = std::string(
                               // Fast DDS 2.9's own teardown deletes with a size
                               // AddressSanitizer takes for a mismatch.
                               "ASAN_OPTIONS=detect_leaks=0:new_delete_type_mismatch=0 "
                               "timeout -k 5 120 ") +
                           FASTDDS_PEER +
                           " --domain " + std::to_string(domain) +
                           " --image-topic interop/image --images " + std::to_string(frames) +
                           " --twist-topic interop/cmd_vel --twists 1" +
                           " > " + (dir / "peer.jsonl").string() + " 2> " +
                           (dir / "peer.err").string();
  const std::string kestrel = std::string("timeout -k 5 120 ") + KESTREL_RUNNER + " run " +
                              (dir / "interop.json").string() + " --report " +
                              (dir / "run.json").string() + " > " + (dir / "kestrel.log").string() +
                              " 2>&1";
  auto c = kestrel::test::run_command("sh -c '" + peer + " & p=$!; " + kestrel + "; echo $? > " +
                                      (dir / "kestrel.status").string() + "; wait $p; echo $? > " +
                                      (dir / "peer.status").string() + "'");
  int kestrel_status = -1, peer_status = -1;
  std::ifstream(dir / "kestrel.status") >> kestrel_status;
  std::ifstream(dir / "peer.status") >> peer_status;
  const std::string logs = c.out + text(dir / "kestrel.log") + text(dir / "peer.err");
  ASSERT_EQ(kestrel_status, 0) << logs;
  ASSERT_EQ(peer_status, 0) << logs;

  // Kestrel -> Fast DDS: sensor_msgs/msg/Image, every field.
  auto images = json_lines(dir / "peer.jsonl");
  ASSERT_EQ(images.size(), std::size_t(frames)) << logs;
  const auto now_s = std::chrono::duration_cast<std::chrono::seconds>(
                         std::chrono::system_clock::now().time_since_epoch())
                         .count();
  const auto before_s =
      std::chrono::duration_cast<std::chrono::seconds>(before.time_since_epoch()).count();
  for (int n = 0; n < frames; ++n) {
    const json& m = images[n];
    EXPECT_EQ(m["frame_id"], "bottom_camera#" + std::to_string(n));
    EXPECT_GE(m["stamp_sec"].get<long>(), before_s);
    EXPECT_LE(m["stamp_sec"].get<long>(), now_s);
    EXPECT_LT(m["stamp_nanosec"].get<long>(), 1'000'000'000);
    EXPECT_EQ(m["height"], 144);
    EXPECT_EQ(m["width"], 176);
    EXPECT_EQ(m["encoding"], "mono8");
    EXPECT_EQ(m["is_bigendian"], 0);
    EXPECT_EQ(m["step"], 176);
    EXPECT_EQ(m["data_size"], 176 * 144);
    EXPECT_EQ(m["data_fnv1a"], gradient_fnv1a(176, 144, n)) << "frame " << n;
  }

  // Fast DDS -> Kestrel: geometry_msgs/msg/Twist into Kestrel's forward, right, down, yaw
  // clockwise (angular x and y have no place in a VelocitySetpoint: the peer sends 0).
  auto got = json_lines(dir / "twists.jsonl");
  ASSERT_EQ(got.size(), std::size_t(twists)) << logs;
  // The peer writes from when it matches Kestrel's reader; the reader takes them from when it
  // matches the peer's writer, and keeps the newest 8 when its node falls behind: each one
  // taken is some k, later than the one before, every field of it k's.
  int last_k = -1;
  for (int i = 0; i < twists; ++i) {
    const json& v = got[i]["value"];
    const int k = static_cast<int>(v["vx"].get<double>());  // k + 0.5
    EXPECT_GT(k, last_k);
    last_k = k;
    EXPECT_DOUBLE_EQ(v["vx"].get<double>(), k + 0.5);
    EXPECT_DOUBLE_EQ(v["vy"].get<double>(), 2.0 * k);
    EXPECT_DOUBLE_EQ(v["vz"].get<double>(), -0.25 * k);
    EXPECT_DOUBLE_EQ(v["yaw_rate"].get<double>(), -(0.1 * k - 1.0));
    EXPECT_EQ(got[i]["seq"], i);  // a Twist has no header: numbered by the subscriber
  }
  std::ifstream report(dir / "run.json");
  json run = json::parse(report);
  EXPECT_EQ(run["nodes"]["cmd"]["metrics"]["samples"], twists);
  EXPECT_EQ(run["nodes"]["cmd"]["metrics"]["bytes"], twists * 52);
  EXPECT_EQ(run["nodes"]["pub"]["metrics"]["samples"], frames);
}

}  // namespace
