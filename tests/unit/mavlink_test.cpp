// The MAVLink v2 codec: byte-exact frames against known vectors, every message through the
// parser and back, a stream of garbage, truncated, corrupt, unknown and signed frames that
// loses only the bad ones, and both directions against node-mavlink, an independent
// implementation (tests/tools/mavlink_interop.js).
#include <gtest/gtest.h>
#include <unistd.h>

#include <array>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <kestrel/error.hpp>
#include <kestrel/link/endpoint.hpp>
#include <kestrel/link/mavlink.hpp>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <nlohmann/json.hpp>
#include <random>
#include <sstream>

namespace mav = kestrel::mavlink;

namespace {

std::string to_hex(const std::vector<std::uint8_t>& b) {
  std::string s;
  char buf[3];
  for (auto v : b) {
    std::snprintf(buf, sizeof buf, "%02x", v);
    s += buf;
  }
  return s;
}

std::vector<mav::Frame> parse_all(const std::vector<std::uint8_t>& bytes, mav::Parser& p,
                                  std::size_t chunk = 0) {
  std::vector<mav::Frame> out;
  auto sink = [&](const mav::Frame& f) { out.push_back(f); };
  if (chunk == 0) {
    p.feed(bytes, sink);
  } else {
    for (std::size_t i = 0; i < bytes.size(); i += chunk)
      p.feed(std::span(bytes).subspan(i, std::min(chunk, bytes.size() - i)), sink);
  }
  p.finish();
  return out;
}

mav::SetPositionTargetLocalNed setpoint() {
  return mav::SetPositionTargetLocalNed::body_velocity(1.5f, -0.5f, 0.25f, 0.5f, 1, 1, 1000);
}

}  // namespace

TEST(Mavlink, CrcIsMcrf4xx) {
  const std::string check = "123456789";
  EXPECT_EQ(mav::crc_x25({reinterpret_cast<const std::uint8_t*>(check.data()), check.size()}),
            0x6F91);
}

TEST(Mavlink, FramesMatchKnownVectorsByteForByte) {
  // Computed with node-mavlink and with the C library's rules (trim trailing zeros, keep one).
  mav::Encoder enc(1, mav::kCompOnboardComputer);
  std::vector<std::uint8_t> out;
  enc.encode(mav::Heartbeat::companion(), out);
  EXPECT_EQ(to_hex(out), "fd0900000001bf000000000000001208000403aec6");
  out.clear();
  enc.encode(setpoint(), out);
  EXPECT_EQ(to_hex(out),
            "fd3500000101bf540000"              // header: len 53, seq 1, msgid 84
            "e8030000"                          // time_boot_ms 1000
            "000000000000000000000000"          // x, y, z
            "0000c03f000000bf0000803e"          // vx 1.5, vy -0.5, vz 0.25
            "00000000000000000000000000000000"  // afx, afy, afz, yaw
            "0000003f"                          // yaw_rate 0.5
            "c705010108"                        // type_mask, target 1/1, frame 8
            "3cfa");                            // checksum
  out.clear();
  enc.encode(mav::Attitude{}, out);  // all zero: one payload byte kept
  EXPECT_EQ(to_hex(out), "fd0100000201bf1e000000be4e");
  EXPECT_EQ(enc.next_seq(), 3);
}

TEST(Mavlink, EveryMessageComesBackAsItWasSent) {
  mav::Encoder enc(42, 7);
  mav::Attitude att{123, 0.1f, -0.2f, 3.1f, 0.01f, -0.02f, 0};  // yawspeed 0: trimmed
  mav::LocalPositionNed pos{9, 1, -2, -30, 0.5f, 0, 0};
  mav::CommandLong cmd;
  cmd.param[0] = 1;
  cmd.param[6] = -7.5f;
  cmd.command = 400;
  cmd.target_system = 1;
  cmd.target_component = 1;
  cmd.confirmation = 3;
  std::vector<std::uint8_t> bytes;
  for (const mav::Message& m :
       std::vector<mav::Message>{mav::Heartbeat::companion(), att, pos, cmd, setpoint()})
    enc.encode(m, bytes);
  mav::Parser p;
  auto frames = parse_all(bytes, p);
  ASSERT_EQ(frames.size(), 5u);
  for (std::size_t i = 0; i < frames.size(); ++i) {
    EXPECT_EQ(frames[i].seq, i);
    EXPECT_EQ(frames[i].sysid, 42);
    EXPECT_EQ(frames[i].compid, 7);
  }
  auto hb = std::get<mav::Heartbeat>(frames[0].message);
  EXPECT_EQ(hb.type, 18);
  EXPECT_EQ(hb.autopilot, 8);
  EXPECT_EQ(hb.system_status, 4);
  EXPECT_EQ(hb.mavlink_version, 3);
  auto a = std::get<mav::Attitude>(frames[1].message);
  EXPECT_EQ(a.time_boot_ms, 123u);
  EXPECT_EQ(a.roll, 0.1f);
  EXPECT_EQ(a.pitch, -0.2f);
  EXPECT_EQ(a.yaw, 3.1f);
  EXPECT_EQ(a.pitchspeed, -0.02f);
  EXPECT_EQ(a.yawspeed, 0.0f);
  auto l = std::get<mav::LocalPositionNed>(frames[2].message);
  EXPECT_EQ(l.z, -30.0f);
  EXPECT_EQ(l.vx, 0.5f);
  auto c = std::get<mav::CommandLong>(frames[3].message);
  EXPECT_EQ(c.param[0], 1.0f);
  EXPECT_EQ(c.param[6], -7.5f);
  EXPECT_EQ(c.command, 400);
  EXPECT_EQ(c.confirmation, 3);
  auto s = std::get<mav::SetPositionTargetLocalNed>(frames[4].message);
  EXPECT_EQ(s.type_mask, mav::SetPositionTargetLocalNed::kVelocityAndYawRate);
  EXPECT_EQ(s.coordinate_frame, 8);
  EXPECT_EQ(s.vx, 1.5f);
  EXPECT_EQ(s.vy, -0.5f);
  EXPECT_EQ(s.vz, 0.25f);
  EXPECT_EQ(s.yaw_rate, 0.5f);
  EXPECT_EQ(s.x, 0.0f);
  EXPECT_EQ(p.stats().frames, 5u);
  EXPECT_EQ(p.stats().bad_crc + p.stats().unknown + p.stats().skipped_bytes, 0u);
  EXPECT_EQ(mav::message_name(84), "SET_POSITION_TARGET_LOCAL_NED");
  EXPECT_EQ(mav::message_name(1234), "");
}

TEST(Mavlink, ABadStreamLosesOnlyTheBadFrames) {
  mav::Encoder enc(1, 1);
  std::vector<std::uint8_t> good[4];
  for (int i = 0; i < 4; ++i) {
    mav::Attitude a;
    a.time_boot_ms = 1000u + unsigned(i);
    a.roll = 0.5f * float(i + 1);
    enc.encode(a, good[i]);
  }
  std::vector<std::uint8_t> corrupt;
  enc.encode(setpoint(), corrupt);
  corrupt[20] ^= 0x40;  // a payload bit flipped: the checksum fails
  std::vector<std::uint8_t> truncated;
  enc.encode(mav::Heartbeat::companion(), truncated);
  truncated.resize(truncated.size() / 2);  // cut off mid-frame, the next frame right after
  std::vector<std::uint8_t> unknown = {0xFD, 4, 0, 0, 0, 1, 1, 0x39, 0x30, 0, 1, 2, 3, 4, 9, 9};
  std::vector<std::uint8_t> bad_flags = good[0];
  bad_flags[2] = 0x02;  // an incompat flag nobody defined
  // The good frame 0, signed: 13 bytes of signature after the checksum.
  std::vector<std::uint8_t> signed_frame = good[0];
  signed_frame[2] = mav::kIflagSigned;
  {
    std::vector<std::uint8_t> body(signed_frame.begin() + 1, signed_frame.end() - 2);
    std::uint16_t crc = mav::crc_x25(body);
    const std::uint8_t extra = 39;  // ATTITUDE's CRC_EXTRA
    crc = mav::crc_x25({&extra, 1}, crc);
    signed_frame[signed_frame.size() - 2] = std::uint8_t(crc);
    signed_frame[signed_frame.size() - 1] = std::uint8_t(crc >> 8);
    for (int i = 0; i < 13; ++i) signed_frame.push_back(std::uint8_t(0xA0 + i));
  }
  std::vector<std::uint8_t> stream = {0x00, 0xFD, 0x13, 0x37, 0xFE, 0xFD};  // garbage, stray STX
  auto add = [&](const std::vector<std::uint8_t>& b) {
    stream.insert(stream.end(), b.begin(), b.end());
  };
  add(good[0]);
  add(truncated);
  add(good[1]);
  add(corrupt);
  add(unknown);
  add(good[2]);
  add(bad_flags);
  add(signed_frame);
  add({0xFD, 0xFD, 0x01});
  add(good[3]);
  // Whole, and in chunks of every size from 1 to 40 bytes: the same frames either way.
  for (std::size_t chunk = 0; chunk <= 40; ++chunk) {
    mav::Parser p;
    auto frames = parse_all(stream, p, chunk);
    ASSERT_EQ(frames.size(), 5u) << "chunk " << chunk;
    const std::uint32_t want[] = {1000, 1001, 1002, 1000, 1003};
    for (std::size_t i = 0; i < 5; ++i) {
      EXPECT_EQ(std::get<mav::Attitude>(frames[i].message).time_boot_ms, want[i])
          << "chunk " << chunk << " frame " << i;
    }
    EXPECT_TRUE(frames[3].signed_frame);
    EXPECT_EQ(p.stats().frames, 5u);
    EXPECT_GE(p.stats().bad_crc, 2u);  // the corrupt frame and the truncated one
    EXPECT_GE(p.stats().unknown, 1u);
    EXPECT_GE(p.stats().bad_flags, 1u);
    EXPECT_GT(p.stats().skipped_bytes, 0u);
    EXPECT_EQ(p.pending(), 0u);
  }
}

TEST(Mavlink, RandomNoiseNeverCrashesAndGoodFramesAfterItArrive) {
  std::mt19937 rng(5);
  for (int round = 0; round < 50; ++round) {
    std::vector<std::uint8_t> stream(2000);
    for (auto& b : stream) b = std::uint8_t(rng() % 8 == 0 ? 0xFD : rng());
    mav::Encoder enc(3, 3);
    enc.encode(mav::Heartbeat::companion(), stream);
    // A frame's worth of zeros: a fake header from the noise cannot swallow the good frame.
    stream.insert(stream.end(), 300, 0);
    enc.encode(setpoint(), stream);
    mav::Parser p;
    auto frames = parse_all(stream, p, 64);
    ASSERT_FALSE(frames.empty());
    EXPECT_TRUE(std::holds_alternative<mav::SetPositionTargetLocalNed>(frames.back().message));
  }
}

// Both directions against node-mavlink, installed by .ci/install-deps.
class MavlinkInterop : public testing::Test {
 protected:
  void SetUp() override {
    tools_ = std::filesystem::path(KESTREL_SOURCE_DIR) / "build/tools/node_modules";
    ASSERT_TRUE(std::filesystem::exists(tools_ / "node-mavlink/package.json"))
        << "node-mavlink is not installed in " << tools_ << ": run .ci/install-deps";
    dir_ =
        std::filesystem::temp_directory_path() / ("kestrel_mavlink_" + std::to_string(::getpid()));
    std::filesystem::create_directories(dir_);
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  std::string node(const std::string& mode, const std::filesystem::path& file) {
    std::string cmd = "NODE_PATH='" + tools_.string() + "' node '" + KESTREL_SOURCE_DIR +
                      "/tests/tools/mavlink_interop.js' " + mode + " '" + file.string() + "'";
    std::string out;
    FILE* f = popen(cmd.c_str(), "r");
    if (!f) return out;
    char buf[4096];
    while (std::size_t n = std::fread(buf, 1, sizeof buf, f)) out.append(buf, n);
    EXPECT_EQ(pclose(f), 0) << cmd << "\n" << out;
    return out;
  }
  std::filesystem::path tools_, dir_;
};

TEST_F(MavlinkInterop, NodeMavlinkDecodesEveryFieldOfOurFrames) {
  mav::Encoder enc(1, mav::kCompOnboardComputer);
  std::vector<std::uint8_t> bytes;
  enc.encode(mav::Heartbeat::companion(), bytes);
  enc.encode(setpoint(), bytes);
  enc.encode(mav::Attitude{77, 0.25f, -0.5f, 1.0f, 0, 0, 0}, bytes);
  mav::CommandLong cmd;
  cmd.param[1] = 21196;
  cmd.command = 400;
  cmd.target_system = 1;
  cmd.target_component = 1;
  enc.encode(cmd, bytes);
  enc.encode(mav::LocalPositionNed{5, 1, 2, 3, 4, 5, 6}, bytes);
  std::vector<std::uint8_t> bad;
  enc.encode(setpoint(), bad);
  bad[15] ^= 1;  // node-mavlink must refuse it too
  bytes.insert(bytes.end(), bad.begin(), bad.end());
  std::ofstream(dir_ / "ours.bin", std::ios::binary)
      .write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
  std::istringstream lines(node("decode", dir_ / "ours.bin"));
  std::vector<nlohmann::json> got;
  for (std::string line; std::getline(lines, line);) got.push_back(nlohmann::json::parse(line));
  ASSERT_EQ(got.size(), 6u);
  EXPECT_EQ(got[5]["valid"], 5);
  EXPECT_EQ(got[5]["invalid"], 1);
  const auto& hb = got[0];
  EXPECT_EQ(hb["name"], "HEARTBEAT");
  EXPECT_EQ(hb["sysid"], 1);
  EXPECT_EQ(hb["compid"], 191);
  EXPECT_EQ(hb["fields"]["type"], 18);
  EXPECT_EQ(hb["fields"]["autopilot"], 8);
  EXPECT_EQ(hb["fields"]["systemStatus"], 4);
  EXPECT_EQ(hb["fields"]["mavlinkVersion"], 3);
  const auto& sp = got[1]["fields"];
  EXPECT_EQ(got[1]["name"], "SET_POSITION_TARGET_LOCAL_NED");
  EXPECT_EQ(got[1]["seq"], 1);
  EXPECT_EQ(sp["timeBootMs"], 1000);
  EXPECT_EQ(sp["typeMask"], 0x05C7);
  EXPECT_EQ(sp["coordinateFrame"], 8);
  EXPECT_EQ(sp["targetSystem"], 1);
  EXPECT_EQ(sp["targetComponent"], 1);
  EXPECT_EQ(sp["vx"], 1.5);
  EXPECT_EQ(sp["vy"], -0.5);
  EXPECT_EQ(sp["vz"], 0.25);
  EXPECT_EQ(sp["yawRate"], 0.5);
  for (const char* zero : {"x", "y", "z", "afx", "afy", "afz", "yaw"}) EXPECT_EQ(sp[zero], 0);
  const auto& att = got[2]["fields"];
  EXPECT_EQ(att["timeBootMs"], 77);
  EXPECT_EQ(att["roll"], 0.25);
  EXPECT_EQ(att["pitch"], -0.5);
  EXPECT_EQ(att["yaw"], 1.0);
  EXPECT_EQ(att["yawspeed"], 0);
  EXPECT_EQ(got[3]["fields"]["command"], 400);
  EXPECT_EQ(got[3]["fields"]["_param2"], 21196);
  EXPECT_EQ(got[4]["name"], "LOCAL_POSITION_NED");
  EXPECT_EQ(got[4]["fields"]["vz"], 6);
}

TEST_F(MavlinkInterop, OurParserReadsNodeMavlinksFrames) {
  node("encode", dir_ / "theirs.bin");
  std::ifstream in(dir_ / "theirs.bin", std::ios::binary);
  std::vector<std::uint8_t> bytes((std::istreambuf_iterator<char>(in)), {});
  ASSERT_FALSE(bytes.empty());
  mav::Parser p;
  auto frames = parse_all(bytes, p, 7);
  ASSERT_EQ(frames.size(), 5u);
  EXPECT_EQ(p.stats().bad_crc + p.stats().unknown + p.stats().skipped_bytes, 0u);
  for (std::size_t i = 0; i < 5; ++i) {
    EXPECT_EQ(frames[i].sysid, 7);
    EXPECT_EQ(frames[i].compid, 1);
    EXPECT_EQ(frames[i].seq, 10 + i);
  }
  auto hb = std::get<mav::Heartbeat>(frames[0].message);
  EXPECT_EQ(hb.type, 2);
  EXPECT_EQ(hb.autopilot, 12);
  EXPECT_EQ(hb.base_mode, 129);
  EXPECT_EQ(hb.custom_mode, 393216u);
  EXPECT_EQ(hb.mavlink_version, 3);
  auto att = std::get<mav::Attitude>(frames[1].message);
  EXPECT_EQ(att.time_boot_ms, 123456u);
  EXPECT_EQ(att.roll, 0.25f);
  EXPECT_EQ(att.pitch, -0.125f);
  EXPECT_EQ(att.yaw, 3.0f);
  EXPECT_EQ(att.pitchspeed, -0.75f);
  EXPECT_EQ(att.yawspeed, 0.0f);
  auto pos = std::get<mav::LocalPositionNed>(frames[2].message);
  EXPECT_EQ(pos.y, -2.25f);
  EXPECT_EQ(pos.z, -10.0f);
  EXPECT_EQ(pos.vz, -0.25f);
  auto cmd = std::get<mav::CommandLong>(frames[3].message);
  EXPECT_EQ(cmd.command, 400);
  EXPECT_EQ(cmd.param[0], 1.0f);
  EXPECT_EQ(cmd.param[1], 21196.0f);
  EXPECT_EQ(cmd.target_component, 191);
  EXPECT_EQ(cmd.confirmation, 2);
  auto sp = std::get<mav::SetPositionTargetLocalNed>(frames[4].message);
  EXPECT_EQ(sp.type_mask, 0x05C7);
  EXPECT_EQ(sp.coordinate_frame, 8);
  EXPECT_EQ(sp.vx, 2.0f);
  EXPECT_EQ(sp.vy, -1.0f);
  EXPECT_EQ(sp.vz, 0.5f);
  EXPECT_EQ(sp.yaw_rate, -0.3f);
}

// The mavlink_out sink against a UDP port of the test's own, read with the codec's parser.
class MavlinkOutNode : public testing::Test {
 protected:
  // Frames that reach the test's port until `done` says so, or 20 s pass (a hang fails).
  std::vector<mav::Frame> receive_until(
      const std::function<bool(const std::vector<mav::Frame>&)>& done) {
    std::vector<mav::Frame> frames;
    std::uint8_t buf[2048];
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
    while (!done(frames) && std::chrono::steady_clock::now() < deadline) {
      std::size_t n = port_.receive(buf, std::chrono::milliseconds(100));
      parser_.feed({buf, n}, [&](const mav::Frame& f) { frames.push_back(f); });
    }
    return frames;
  }
  std::string endpoint() const { return "udp:127.0.0.1:" + std::to_string(port_.local_port()); }
  kestrel::link::Endpoint port_{"udpin:0"};
  mav::Parser parser_;
};

TEST_F(MavlinkOutNode, SendsEverySetpointAsABodyVelocityTarget) {
  kestrel::testing::Harness h("mavlink_out", {{"endpoint", endpoint()},
                                              {"sysid", 5},
                                              {"target_system", 9},
                                              {"target_component", 2},
                                              {"heartbeat_hz", 0}});
  for (int i = 0; i < 20; ++i) {
    h.input("velocity", kestrel::VelocitySetpoint{0.1 * i, -0.05 * i, 0.5, 0.01 * i});
    h.process();
  }
  auto frames = receive_until([](const auto& f) { return f.size() >= 20; });
  h.stop();
  ASSERT_EQ(frames.size(), 20u);
  for (int i = 0; i < 20; ++i) {
    const auto& f = frames[static_cast<std::size_t>(i)];
    EXPECT_EQ(f.seq, i);
    EXPECT_EQ(f.sysid, 5);
    EXPECT_EQ(f.compid, mav::kCompOnboardComputer);
    auto sp = std::get<mav::SetPositionTargetLocalNed>(f.message);
    EXPECT_FLOAT_EQ(sp.vx, 0.1f * float(i));
    EXPECT_FLOAT_EQ(sp.vy, -0.05f * float(i));
    EXPECT_FLOAT_EQ(sp.vz, 0.5f);
    EXPECT_FLOAT_EQ(sp.yaw_rate, 0.01f * float(i));
    EXPECT_EQ(sp.type_mask, 0x05C7);
    EXPECT_EQ(sp.coordinate_frame, 8);
    EXPECT_EQ(sp.target_system, 9);
    EXPECT_EQ(sp.target_component, 2);
  }
  EXPECT_EQ(h.metrics()["sent"], 20);
}

TEST_F(MavlinkOutNode, HeartbeatsFlowWithoutCommands) {
  kestrel::testing::Harness h("mavlink_out", {{"endpoint", endpoint()}, {"heartbeat_hz", 50}});
  h.input("velocity", kestrel::VelocitySetpoint{});
  h.process();  // starts the node; no command after this one
  auto frames = receive_until([](const auto& f) { return f.size() >= 5; });
  h.stop();
  ASSERT_GE(frames.size(), 5u);
  int beats = 0;
  for (std::size_t i = 0; i < frames.size(); ++i) {
    EXPECT_EQ(frames[i].seq, i);  // one sequence for both kinds of message
    if (auto* hb = std::get_if<mav::Heartbeat>(&frames[i].message)) {
      ++beats;
      EXPECT_EQ(hb->type, 18);
      EXPECT_EQ(hb->autopilot, 8);
      EXPECT_EQ(hb->mavlink_version, 3);
    }
  }
  EXPECT_GE(beats, 4);
}

TEST(MavlinkOutErrors, ABadEndpointFailsAtStartSayingWhat) {
  using kestrel::ErrorCode;
  // An unknown kind, no port, a port out of range, a listening endpoint (a sink does not
  // read), a bad baud rate: the param is wrong. No such device, a file that is not a
  // terminal: it cannot be opened.
  const std::pair<const char*, ErrorCode> cases[] = {
      {"tcp:127.0.0.1:5760", ErrorCode::kParam},    {"udp:127.0.0.1", ErrorCode::kParam},
      {"udp:127.0.0.1:99999", ErrorCode::kParam},   {"udpin:14550", ErrorCode::kParam},
      {"serial:/dev/null:1234", ErrorCode::kParam}, {"serial:/nonexistent/tty", ErrorCode::kIo},
      {"serial:/dev/null", ErrorCode::kIo}};
  for (const auto& [bad, code] : cases) {
    kestrel::testing::Harness h("mavlink_out", {{"endpoint", bad}});
    h.input("velocity", kestrel::VelocitySetpoint{});
    try {
      h.process();
      ADD_FAILURE() << bad << " was accepted";
    } catch (const kestrel::Error& e) {
      EXPECT_NE(std::string(e.what()).find(bad), std::string::npos) << e.what();
      EXPECT_EQ(e.code(), code) << bad << ": " << e.what();
    }
  }
}

// The mavlink_in source on a free port, fed by the test's own sender.
class MavlinkInNode : public testing::Test {
 protected:
  // Ticks `h` until it emits (or ends, or 20 s pass): the attitudes emitted.
  static std::vector<std::shared_ptr<const kestrel::Attitude>> tick_until_emitted(
      kestrel::testing::Harness& h, std::size_t want) {
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
    while (h.outputs<kestrel::Attitude>("attitude").size() < want && !h.ended() &&
           std::chrono::steady_clock::now() < deadline)
      h.process();
    return h.outputs<kestrel::Attitude>("attitude");
  }
  // Starts `h` (one tick that finds nothing) and connects a sender to the port it took.
  static kestrel::link::Endpoint connect(kestrel::testing::Harness& h) {
    h.process();
    return kestrel::link::Endpoint("udp:127.0.0.1:" +
                                   std::to_string(h.metrics()["local_port"].get<int>()));
  }
  static std::vector<std::uint8_t> attitude(mav::Encoder& enc, float roll) {
    std::vector<std::uint8_t> out;
    enc.encode(mav::Attitude{10, roll, -roll, 2 * roll, 0, 0, 0}, out);
    return out;
  }
};

TEST_F(MavlinkInNode, EmitsTheNewestAttitudeAndCountsWhatItDropped) {
  kestrel::testing::Harness h("mavlink_in", {{"endpoint", "udpin:0"}, {"wait_s", 0.05}});
  auto fc = connect(h);
  EXPECT_TRUE(h.outputs<kestrel::Attitude>("attitude").empty());
  mav::Encoder enc(1, mav::kCompAutopilot);
  std::vector<std::uint8_t> datagram;
  enc.encode(mav::Heartbeat{0, 2, 12, 0, 4, 3}, datagram);
  datagram.insert(datagram.end(), {0x55, 0xFD, 0x00, 0x13});
  auto corrupt = attitude(enc, 0.7f);
  corrupt[12] ^= 0x10;
  for (const auto& part : {corrupt, attitude(enc, 0.1f), attitude(enc, 0.2f)})
    datagram.insert(datagram.end(), part.begin(), part.end());
  fc.send(datagram);
  auto got = tick_until_emitted(h, 1);
  ASSERT_EQ(got.size(), 1u);  // of the two, the newer
  EXPECT_NEAR(got[0]->roll, 0.2, 1e-7);
  EXPECT_NEAR(got[0]->pitch, -0.2, 1e-7);
  EXPECT_NEAR(got[0]->yaw, 0.4, 1e-7);
  auto m = h.metrics();
  EXPECT_EQ(m["attitudes"], 2);
  EXPECT_EQ(m["heartbeats"], 1);
  EXPECT_EQ(m["frames"], 3);
  EXPECT_GE(m["bad_crc"].get<int>(), 1);
  EXPECT_GT(m["skipped_bytes"].get<int>(), 0);
  // Later attitudes come one a tick, each stamped when it arrived.
  fc.send(attitude(enc, 0.3f));
  got = tick_until_emitted(h, 2);
  ASSERT_EQ(got.size(), 2u);
  EXPECT_NEAR(got[1]->roll, 0.3, 1e-7);
  auto packets = h.packets("attitude");
  EXPECT_GT(packets[1].header.capture_ns, packets[0].header.capture_ns);
  h.stop();
}

TEST_F(MavlinkInNode, EndsAfterCountOrWhenTheLinkGoesQuiet) {
  {
    kestrel::testing::Harness h("mavlink_in",
                                {{"endpoint", "udpin:0"}, {"wait_s", 0.05}, {"count", 2}});
    auto fc = connect(h);
    mav::Encoder enc(1, 1);
    for (float roll : {0.1f, 0.2f, 0.3f}) {
      fc.send(attitude(enc, roll));
      tick_until_emitted(h, h.outputs<kestrel::Attitude>("attitude").size() + 1);
    }
    EXPECT_EQ(h.outputs<kestrel::Attitude>("attitude").size(), 2u);
    EXPECT_TRUE(h.ended());
    h.stop();
  }
  kestrel::testing::Harness h("mavlink_in",
                              {{"endpoint", "udpin:0"}, {"wait_s", 0.02}, {"idle_end_s", 0.1}});
  tick_until_emitted(h, 1);  // nothing ever comes
  EXPECT_TRUE(h.ended());
  EXPECT_TRUE(h.outputs<kestrel::Attitude>("attitude").empty());
  h.stop();
}

TEST_F(MavlinkInNode, FromSysidIgnoresOtherSystems) {
  kestrel::testing::Harness h("mavlink_in",
                              {{"endpoint", "udpin:0"}, {"wait_s", 0.05}, {"from_sysid", 7}});
  auto fc = connect(h);
  mav::Encoder other(3, 1), ours(7, 1);
  auto bytes = attitude(other, 0.9f);
  auto mine = attitude(ours, 0.4f);
  bytes.insert(bytes.end(), mine.begin(), mine.end());
  fc.send(bytes);
  auto got = tick_until_emitted(h, 1);
  ASSERT_EQ(got.size(), 1u);
  EXPECT_NEAR(got[0]->roll, 0.4, 1e-7);
  EXPECT_EQ(h.metrics()["attitudes"], 1);
  h.stop();
}
