// The cap mission split over DDS: graphs/cap_drone.json and graphs/cap_ground.json as two
// kestrel processes, the loop closed across them.
#include <gtest/gtest.h>
#include <signal.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>
#include <string>

#include "test_util.hpp"

namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;

const std::string kRunner = KESTREL_RUNNER;
const std::string kGraphs = std::string(KESTREL_SOURCE_DIR) + "/graphs/";
// Every process the tests start ends within two minutes: a half that never meets the other
// would wait without end, and the test with it until ctest's limit.
const std::string kBounded = "timeout -k 5 120 ";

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
      drone_prefix + " " + kBounded + kRunner + " run " + kGraphs + "cap_drone.json --set camera.count=" +
      std::to_string(frames) + domain_sets(domain, {"mask_out", "truth_out", "commands"}) +
      extra_sets + " --report " + (dir / "drone.json").string() + " > " +
      (dir / "drone.log").string() + " 2>&1";
  const std::string ground =
      ground_prefix + " " + kBounded + kRunner + " run " + kGraphs + "cap_ground.json" +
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

// Every frame from the first the ground took went out, came in, was scored and commanded,
// and (but for the first few) its command came back. Frames written before the far reader had
// matched the writer never come (DDS's volatile durability): a few at most, at the start.
void expect_every_frame_after_the_first(const SplitRun& r, int frames) {
  const json& mask_out = r.drone["nodes"]["mask_out"]["metrics"];
  EXPECT_EQ(mask_out["samples"], frames);
  for (const char* topic : {"mask", "truth"}) {
    const json& m = r.ground["nodes"][topic]["metrics"];
    const int first = m["first_seq"].get<int>();
    EXPECT_GE(first, 0) << topic;
    EXPECT_LT(first, 30) << topic;
    EXPECT_EQ(m["samples"].get<int>() + first, frames) << topic;
    EXPECT_EQ(m["lost"], 0) << topic;
    EXPECT_EQ(m["bad"], 0) << topic;
  }
  const json& mask = r.ground["nodes"]["mask"]["metrics"];
  const int taken = mask["samples"].get<int>();
  // Each sample holds the 176 x 144 mask, and the ground took no more than the drone sent.
  EXPECT_GT(mask["bytes"].get<double>(), taken * 176.0 * 144.0);
  EXPECT_LE(mask["bytes"].get<double>(), mask_out["bytes"].get<double>());
  const int scored = r.ground["nodes"]["score"]["metrics"]["frames"].get<int>();
  EXPECT_GE(scored, frames - 30);
  EXPECT_LE(scored, taken);
  EXPECT_EQ(r.ground["nodes"]["cmd_out"]["metrics"]["samples"], taken);
  EXPECT_GE(r.drone["nodes"]["commands"]["metrics"]["samples"].get<int>(), taken - 30);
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
  const fs::path top = kestrel::test::scratch_dir("dds_split");
  for (bool ground_first : {true, false}) {
    const fs::path dir = top / (ground_first ? "ground_first" : "drone_first");
    fs::create_directories(dir);
    SplitRun r = run_split(dir, 70 + ground_first, 240, ground_first);
    ASSERT_EQ(r.drone_status, 0) << r.out << logs(dir);
    ASSERT_EQ(r.ground_status, 0) << r.out << logs(dir);
    const json& score = r.ground["nodes"]["score"]["metrics"];
    EXPECT_GE(score["in_view_fraction"].get<double>(), 0.95) << logs(dir);
    expect_every_frame_after_the_first(r, 240);
    // The ground's latencies start at the drone's camera: above its own nodes' time, and
    // the command's round trip above the ground's.
    const double ground_ms = r.ground["nodes"]["score"]["latency_ns"]["p50"].get<double>() / 1e6;
    const double trip_ms = r.drone["nodes"]["commands"]["latency_ns"]["p50"].get<double>() / 1e6;
    const double mask_ms = r.ground["nodes"]["mask"]["latency_ns"]["p50"].get<double>() / 1e6;
    EXPECT_GT(mask_ms, 0.0);
    EXPECT_GT(ground_ms, mask_ms);
    EXPECT_GT(trip_ms, mask_ms);
    EXPECT_LT(trip_ms, 1000.0);
    std::printf("loopback split (%s first): in view %.3f, centre error %.2f px, mask p50 %.2f ms, "
                "ground end p50 %.2f ms, command round trip p50 %.2f ms\n",
                ground_first ? "ground" : "drone", score["in_view_fraction"].get<double>(),
                score["center_error_mean_px"].get<double>(), mask_ms, ground_ms, trip_ms);
  }
}

// A network namespace of its own with only its loopback up: the UDP datagrams a run in it
// sends are counted apart from everything else on the machine (/proc/net/snmp).
class LoopbackNamespace {
 public:
  explicit LoopbackNamespace(const std::string& name) : name_(name) {
    for (const std::string& step :
         {"ip netns add " + name_, "ip netns exec " + name_ + " ip link set lo up"}) {
      auto c = kestrel::test::run_command(step);
      if (c.status != 0) {
        why_ = "'" + step + "' failed: " + c.out;
        return;
      }
    }
    ok_ = true;
  }
  ~LoopbackNamespace() { kestrel::test::run_command("ip netns del " + name_); }
  bool ok() const { return ok_; }
  const std::string& why() const { return why_; }
  std::string exec() const { return ok_ ? "ip netns exec " + name_ : ""; }
  // Udp OutDatagrams so far; -1 if it cannot be read.
  long udp_out() const {
    auto c = kestrel::test::run_command(exec() + " cat /proc/net/snmp");
    std::istringstream in(c.out);
    std::string names, values;
    while (std::getline(in, names)) {
      if (names.rfind("Udp: ", 0) != 0 || !std::getline(in, values)) continue;
      std::istringstream n(names), v(values);
      std::string name, value;
      while (n >> name && v >> value) {
        if (name == "OutDatagrams") return std::stol(value);
      }
    }
    return -1;
  }

 private:
  std::string name_, why_;
  bool ok_ = false;
};

// A publisher that falls behind packs what waits in its queue into shared messages: here its
// first write waits for the far reader to match while the source fills the 16-packet queue
// (pipelined executor). Every image still reaches the other process, in order, and (in a
// namespace of their own, where the datagrams can be counted) the 4.8 kB images go about a
// dozen to a datagram (of up to 65 500 bytes) where each had one of its own with batch off.
// A sequential publisher, whose queue is empty whenever it runs, sends each at once with
// batch on and no linger: what it writes is never held for a sample that is not queued. With
// a linger (20 ms here, so that a slow sanitizer build's writes, faster than one in 10 ms,
// count as fast too), they share datagrams again.
TEST(DdsBatching, APublisherBehindItsQueuePacksSamplesAndLosesNone) {
  LoopbackNamespace ns("kb" + std::to_string(getpid() % 100000));
  const fs::path dir = kestrel::test::scratch_dir("dds_batch");
  const int frames = 300;
  // Each pair of processes is bounded apart, so that all four end within ctest's limit.
  const std::string bounded = "timeout -k 5 50 ";
  struct Case {
    const char* name;
    const char* executor;
    bool batch;
    double linger_us;
    long datagrams = -1;
  };
  // Without a linger, only a publisher behind its queue batches; with one, a sequential
  // publisher whose writes come fast does too.
  Case cases[] = {{"pipelined, batch", "pipelined", true, 0},
                  {"pipelined, no batch", "pipelined", false, 0},
                  {"sequential, batch", "sequential", true, 0},
                  {"sequential, batch, linger", "sequential", true, 20000}};
  for (Case& k : cases) {
    SCOPED_TRACE(k.name);
    const bool batch = k.batch;
    auto link = [](json more) {
      more.update({{"topic", "test/batch"}, {"domain", 73}});
      return more;
    };
    json pub = {{"name", "batch_pub"},
                {"executor", {{"kind", k.executor}}},
                {"nodes",
                 {{{"id", "frame"},
                   {"type", "test_pattern"},
                   {"params", {{"width", 80}, {"height", 60}, {"encoding", "mono8"},
                               {"pattern", "still"}, {"count", frames}}}},
                  {{"id", "pub"},
                   {"type", "dds_publish"},
                   {"inputs", {{"image", "frame.image"}}},
                   {"params", link({{"wait_readers", 1},
                                    {"batch", batch},
                                    {"linger_us", k.linger_us}})}}}}};
    json sub = {{"name", "batch_sub"},
                {"nodes",
                 {{{"id", "sub"},
                   {"type", "dds_subscribe"},
                   {"params", link({{"count", frames}, {"queue", frames}})}}}}};
    std::ofstream(dir / "pub.json") << pub.dump();
    std::ofstream(dir / "sub.json") << sub.dump();
    const long before = ns.ok() ? ns.udp_out() : -1;
    const std::string run = ns.exec() + " " + bounded + kRunner + " run ";
    auto c = kestrel::test::run_command(
        "sh -c '" + run + (dir / "sub.json").string() + " --report " +
        (dir / "sub_report.json").string() + " > " + (dir / "sub.log").string() +
        " 2>&1 & p=$!; " + run + (dir / "pub.json").string() + " --report " +
        (dir / "pub_report.json").string() + " > " + (dir / "pub.log").string() +
        " 2>&1; s=$?; wait $p || s=1; exit $s'");
    auto text = [&](const char* f) {
      std::ifstream in(dir / f);
      return std::string(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
    };
    ASSERT_EQ(c.status, 0) << c.out << text("pub.log") << text("sub.log");
    if (ns.ok() && before >= 0) k.datagrams = ns.udp_out() - before;
    std::ifstream pin(dir / "pub_report.json"), sin(dir / "sub_report.json");
    const json pm = json::parse(pin)["nodes"]["pub"]["metrics"];
    const json sm = json::parse(sin)["nodes"]["sub"]["metrics"];
    EXPECT_EQ(pm["samples"], frames);
    if (batch && std::string(k.executor) == "pipelined") {
      EXPECT_GE(pm["batched"].get<int>(), 1);
    } else {
      EXPECT_EQ(pm["batched"], 0);
    }
    if (k.linger_us > 0) {
      EXPECT_GE(pm["lingered"].get<int>(), frames / 2);
    } else {
      EXPECT_EQ(pm["lingered"], 0);
    }
    EXPECT_EQ(sm["samples"], frames);
    EXPECT_EQ(sm["first_seq"], 0);  // the first write waited for this reader
    EXPECT_EQ(sm["lost"], 0);
    EXPECT_EQ(sm["dropped"], 0);
    EXPECT_EQ(sm["bad"], 0);
  }
  if (!ns.ok()) {  // the delivery was checked all the same, on this machine's loopback
    std::printf("UDP datagrams not counted: no network namespace here: %s\n", ns.why().c_str());
    return;
  }
  std::printf("UDP datagrams sent for %d images of 4.8 kB (both processes): pipelined %ld with "
              "batching, %ld without; sequential with batching %ld, with a linger too %ld\n",
              frames, cases[0].datagrams, cases[1].datagrams, cases[2].datagrams,
              cases[3].datagrams);
  // Discovery, heartbeats and acknowledgements come on top of the data: a few hundred in
  // any run, from one run to the next.
  EXPECT_GT(cases[0].datagrams, frames / 20);
  EXPECT_LT(cases[0].datagrams + frames / 2, cases[1].datagrams);
  EXPECT_LT(cases[0].datagrams + frames / 2, cases[2].datagrams);
  EXPECT_LT(cases[3].datagrams + frames / 2, cases[2].datagrams);
}

// A drone that dies mid-run (SIGKILL: no goodbye on the wire): the ground notices by the
// 30 fps links' liveliness lease (1 s), counts the gap, and ends its run cleanly.
TEST(DdsSplitMission, TheGroundEndsCleanlyWhenTheDroneIsKilledMidRun) {
  const fs::path dir = kestrel::test::scratch_dir("dds_kill");
  const int domain = 72;
  const std::string ground_status = (dir / "ground.status").string();
  auto started = kestrel::test::run_command(
      "sh -c '(" + kBounded + kRunner + " run " + kGraphs + "cap_ground.json" +
      domain_sets(domain, {"mask", "truth", "cmd_out"}) + " --report " +
      (dir / "ground.json").string() + " > " + (dir / "ground.log").string() +
      " 2>&1; echo $? > " + ground_status + ".part; mv " + ground_status + ".part " +
      ground_status + ") > /dev/null 2>&1 & " + kRunner + " run " + kGraphs +
      "cap_drone.json" + domain_sets(domain, {"mask_out", "truth_out", "commands"}) + " > " +
      (dir / "drone.log").string() + " 2>&1 & echo $! > " + (dir / "drone.pid").string() + "'");
  ASSERT_EQ(started.status, 0) << started.out;
  int drone = 0;
  std::ifstream(dir / "drone.pid") >> drone;
  ASSERT_GT(drone, 0);
  auto file_has = [](const fs::path& p, const std::string& what) {
    std::ifstream in(p);
    std::string all((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
    return all.find(what) != std::string::npos;
  };
  // The drone's first 5-second summary ("t=5.0s fps 30.0 ...", t=5.1s and later on a loaded
  // machine): frames have been flowing for a while.
  const std::string summary = "s fps ";
  for (int i = 0; i < 6000 && !file_has(dir / "drone.log", summary); ++i) usleep(10'000);
  ASSERT_TRUE(file_has(dir / "drone.log", summary)) << logs(dir);
  kill(drone, SIGKILL);
  // The status is written aside and renamed: once the file is there, it is whole.
  for (int i = 0; i < 6000 && !fs::exists(ground_status); ++i) usleep(10'000);
  int status = -1;
  std::ifstream(ground_status) >> status;
  ASSERT_EQ(status, 0) << logs(dir);
  std::ifstream in(dir / "ground.json");
  json ground = json::parse(in);
  const json& mask = ground["nodes"]["mask"]["metrics"];
  EXPECT_EQ(mask["gaps"], 1);
  EXPECT_EQ(mask["publishers"], 0);
  const int frames = ground["nodes"]["score"]["metrics"]["frames"].get<int>();
  EXPECT_GT(frames, 100);  // five seconds at 30 fps
  EXPECT_LT(frames, 600);
  EXPECT_TRUE(file_has(dir / "ground.log", "no publisher of 'rt/cap/mask' is left")) << logs(dir);
}

// Two machines: the drone and the ground in network namespaces of their own, joined only by
// this test's UDP relay (tests/interop/udp_relay.cpp) in a third, 20 ms each way and 5% of the
// datagrams lost. The kernel here has no netem qdisc. Each side sees the other at the relay's
// address on its own link: Cyclone DDS advertises that address (ExternalNetworkAddress) and
// sends discovery to it by unicast, from fixed participant indices, so the relay knows the
// ports.
class Namespaces {
 public:
  explicit Namespaces(const std::string& tag) : d_("kd" + tag), g_("kg" + tag), r_("kr" + tag) {
    const std::vector<std::string> steps = {
        "ip netns add " + d_, "ip netns add " + g_, "ip netns add " + r_,
        "ip link add " + d_ + "a type veth peer name " + d_ + "b",
        "ip link add " + g_ + "a type veth peer name " + g_ + "b",
        "ip link set " + d_ + "a netns " + d_, "ip link set " + d_ + "b netns " + r_,
        "ip link set " + g_ + "a netns " + g_, "ip link set " + g_ + "b netns " + r_,
        in(d_, "ip addr add 10.201.1.2/24 dev " + d_ + "a"),
        in(r_, "ip addr add 10.201.1.1/24 dev " + d_ + "b"),
        in(g_, "ip addr add 10.201.2.2/24 dev " + g_ + "a"),
        in(r_, "ip addr add 10.201.2.1/24 dev " + g_ + "b"),
        in(d_, "ip link set " + d_ + "a up"), in(d_, "ip link set lo up"),
        in(g_, "ip link set " + g_ + "a up"), in(g_, "ip link set lo up"),
        in(r_, "ip link set " + d_ + "b up"), in(r_, "ip link set " + g_ + "b up"),
    };
    for (const auto& step : steps) {
      auto c = kestrel::test::run_command(step);
      if (c.status != 0) {
        why_ = "'" + step + "' failed: " + c.out;
        return;
      }
    }
    ok_ = true;
  }
  ~Namespaces() {
    for (const auto& n : {d_, g_, r_}) kestrel::test::run_command("ip netns del " + n);
    // A pair that a failed step left in this namespace (deleting one end deletes both).
    for (const auto& n : {d_, g_}) kestrel::test::run_command("ip link del " + n + "a");
  }
  bool ok() const { return ok_; }
  const std::string& why() const { return why_; }
  std::string drone() const { return "ip netns exec " + d_; }
  std::string ground() const { return "ip netns exec " + g_; }
  std::string relay() const { return "ip netns exec " + r_; }

 private:
  static std::string in(const std::string& ns, const std::string& cmd) {
    return "ip netns exec " + ns + " " + cmd;
  }
  std::string d_, g_, r_, why_;
  bool ok_ = false;
};

// A Cyclone DDS configuration for one side: its own address, the address it is seen at, its
// participant index and its one peer's discovery port.
std::string side_config(const std::string& own, const std::string& seen_at, int index,
                        const std::string& peer) {
  return "<CycloneDDS xmlns=\"https://cdds.io/config\"><Domain Id=\"any\"><General>"
         "<Interfaces><NetworkInterface address=\"" + own + "\"/></Interfaces>"
         "<AllowMulticast>false</AllowMulticast>"
         "<ExternalNetworkAddress>" + seen_at + "</ExternalNetworkAddress></General>"
         "<Discovery><ParticipantIndex>" + std::to_string(index) + "</ParticipantIndex>"
         "<Peers><Peer Address=\"" + peer + "\"/></Peers><SPDPInterval>1s</SPDPInterval>"
         "</Discovery></Domain></CycloneDDS>";
}

TEST(DdsSplitMission, AcrossTwoNetworkNamespacesWithDelayAndLoss) {
  Namespaces ns(std::to_string(getpid() % 100000));
  if (!ns.ok()) GTEST_SKIP() << "network namespaces cannot be made here: " << ns.why();
  fs::path dir = kestrel::test::scratch_dir("dds_netns");
  // Domain 0 in namespaces of their own: discovery 7410 + 2 x index, data one above.
  const int drone_disc = 7410, ground_disc = 7412;
  std::ofstream(dir / "drone.xml")
      << side_config("10.201.1.2", "10.201.2.1", 0, "10.201.1.1:" + std::to_string(ground_disc));
  std::ofstream(dir / "ground.xml")
      << side_config("10.201.2.2", "10.201.1.1", 1, "10.201.2.1:" + std::to_string(drone_disc));
  std::string maps;
  for (int port : {drone_disc, drone_disc + 1})  // the ground sends to the drone's ports
    maps += " --map 10.201.2.1:" + std::to_string(port) + "=10.201.1.2:" + std::to_string(port) +
            "@10.201.1.1";
  for (int port : {ground_disc, ground_disc + 1})
    maps += " --map 10.201.1.1:" + std::to_string(port) + "=10.201.2.2:" + std::to_string(port) +
            "@10.201.2.1";
  const std::string relay_log = (dir / "relay.log").string();
  auto started = kestrel::test::run_command(
      "sh -c '" + ns.relay() + " timeout -k 5 150 " + KESTREL_UDP_RELAY + " --delay-ms 20 --loss 0.05 --seed 7" +
      maps + " > /dev/null 2> " + relay_log + " & echo $! > " + (dir / "relay.pid").string() + "'");
  ASSERT_EQ(started.status, 0) << started.out;
  SplitRun r = run_split(dir, 0, 240, true,
                         "CYCLONEDDS_URI=file://" + (dir / "drone.xml").string() + " " + ns.drone(),
                         "CYCLONEDDS_URI=file://" + (dir / "ground.xml").string() + " " + ns.ground());
  int relay_pid = 0;
  std::ifstream(dir / "relay.pid") >> relay_pid;
  if (relay_pid > 0) kill(relay_pid, SIGTERM);
  // It prints what it relayed and dropped as it ends.
  long relayed = 0, dropped = 0;
  for (int i = 0; i < 500 && relayed == 0; ++i) {
    std::ifstream log(relay_log);
    std::string word;
    log >> word >> relayed >> word >> dropped;
    if (relayed == 0) usleep(10'000);
  }
  EXPECT_GT(relayed, 1000);
  EXPECT_NEAR(static_cast<double>(dropped) / (relayed + dropped), 0.05, 0.025);
  ASSERT_EQ(r.drone_status, 0) << r.out << logs(dir);
  ASSERT_EQ(r.ground_status, 0) << r.out << logs(dir);
  const json& score = r.ground["nodes"]["score"]["metrics"];
  // Reliable samples lost on the link come again: every frame arrives, some late.
  expect_every_frame_after_the_first(r, 240);
  EXPECT_GE(score["in_view_fraction"].get<double>(), 0.95) << logs(dir);
  const double mask_ms = r.ground["nodes"]["mask"]["latency_ns"]["p50"].get<double>() / 1e6;
  EXPECT_GT(mask_ms, 20.0);  // the relay's delay at least
  std::printf("netns split: %ld datagrams relayed, %ld dropped; in view %.3f, centre error "
              "%.2f px, mask p50 %.1f ms, ground end p50 %.1f ms, command round trip p50 %.1f ms\n",
              relayed, dropped, score["in_view_fraction"].get<double>(),
              score["center_error_mean_px"].get<double>(),
              mask_ms, r.ground["nodes"]["score"]["latency_ns"]["p50"].get<double>() / 1e6,
              r.drone["nodes"]["commands"]["latency_ns"]["p50"].get<double>() / 1e6);
}

}  // namespace
