// MAVLink v2 framing for the messages a companion computer exchanges with a flight
// controller: HEARTBEAT, ATTITUDE, LOCAL_POSITION_NED, COMMAND_LONG and
// SET_POSITION_TARGET_LOCAL_NED, from mavlink/mavlink message_definitions/v1.0 (minimal.xml,
// common.xml, version 3). No MAVLink C library is packaged for Debian, so the framing is
// written here after the protocol's serialization guide (mavlink.io/en/guide/serialization):
//   STX 0xFD, len, incompat_flags, compat_flags, seq, sysid, compid, msgid (24 bits, little
//   endian), payload (fields sorted by type size, largest first, little endian; trailing
//   zero bytes trimmed, at least one kept), CRC-16/MCRF4XX (X.25) over everything after STX
//   and then the message's CRC_EXTRA byte, low byte first; a 13-byte signature follows when
//   incompat_flags has bit 0 set (it is skipped, not checked).
//
// Example:
//   kestrel::mavlink::Encoder enc(1, kestrel::mavlink::kCompOnboardComputer);
//   std::vector<std::uint8_t> bytes;
//   enc.encode(kestrel::mavlink::Heartbeat::companion(), bytes);
//   kestrel::mavlink::Parser parser;
//   parser.feed(bytes, [](const kestrel::mavlink::Frame& f) { ... });
#pragma once

#include <cstdint>
#include <functional>
#include <span>
#include <string>
#include <variant>
#include <vector>

namespace kestrel::mavlink {

inline constexpr std::uint8_t kStx = 0xFD;
inline constexpr std::uint8_t kIflagSigned = 0x01;
inline constexpr std::size_t kHeaderLen = 10;              ///< STX to msgid
inline constexpr std::size_t kSignatureLen = 13;           ///< link id, timestamp, signature
inline constexpr std::uint8_t kCompOnboardComputer = 191;  ///< MAV_COMP_ID_ONBOARD_COMPUTER
inline constexpr std::uint8_t kCompAutopilot = 1;          ///< MAV_COMP_ID_AUTOPILOT1

/// CRC-16/MCRF4XX as MAVLink's crc_accumulate: init 0xFFFF, reflected 0x1021, no final XOR.
std::uint16_t crc_x25(std::span<const std::uint8_t> bytes, std::uint16_t crc = 0xFFFF);

/// HEARTBEAT (id 0, minimal.xml).
struct Heartbeat {
  static constexpr std::uint32_t kId = 0;
  std::uint32_t custom_mode = 0;
  std::uint8_t type = 0;           ///< MAV_TYPE (18: onboard controller)
  std::uint8_t autopilot = 0;      ///< MAV_AUTOPILOT (8: invalid, not a flight controller)
  std::uint8_t base_mode = 0;      ///< MAV_MODE_FLAG bits
  std::uint8_t system_status = 0;  ///< MAV_STATE (4: active)
  std::uint8_t mavlink_version = 3;
  /// A companion computer's: MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, active.
  static Heartbeat companion() { return Heartbeat{0, 18, 8, 0, 4, 3}; }
};

/// ATTITUDE (id 30): roll, pitch, yaw in rad (-pi..pi), their rates in rad/s; aeronautical
/// frame (x forward, y right, z down).
struct Attitude {
  static constexpr std::uint32_t kId = 30;
  std::uint32_t time_boot_ms = 0;
  float roll = 0, pitch = 0, yaw = 0;
  float rollspeed = 0, pitchspeed = 0, yawspeed = 0;
};

/// LOCAL_POSITION_NED (id 32): position in m and velocity in m/s, NED.
struct LocalPositionNed {
  static constexpr std::uint32_t kId = 32;
  std::uint32_t time_boot_ms = 0;
  float x = 0, y = 0, z = 0, vx = 0, vy = 0, vz = 0;
};

/// COMMAND_LONG (id 76).
struct CommandLong {
  static constexpr std::uint32_t kId = 76;
  float param[7] = {0, 0, 0, 0, 0, 0, 0};
  std::uint16_t command = 0;  ///< MAV_CMD
  std::uint8_t target_system = 0, target_component = 0, confirmation = 0;
};

/// SET_POSITION_TARGET_LOCAL_NED (id 84). A set bit of `type_mask` ignores that field.
struct SetPositionTargetLocalNed {
  static constexpr std::uint32_t kId = 84;
  /// POSITION_TARGET_TYPEMASK: position, acceleration and yaw ignored; velocity and yaw rate
  /// used (1 + 2 + 4 + 64 + 128 + 256 + 1024).
  static constexpr std::uint16_t kVelocityAndYawRate = 0x05C7;
  static constexpr std::uint8_t kFrameBodyNed = 8;  ///< MAV_FRAME_BODY_NED
  std::uint32_t time_boot_ms = 0;
  float x = 0, y = 0, z = 0, vx = 0, vy = 0, vz = 0, afx = 0, afy = 0, afz = 0;
  float yaw = 0, yaw_rate = 0;
  std::uint16_t type_mask = 0;
  std::uint8_t target_system = 0, target_component = 0, coordinate_frame = 0;
  /// Body velocity (m/s: forward, right, down) and yaw rate (rad/s), nothing else.
  static SetPositionTargetLocalNed body_velocity(float vx, float vy, float vz, float yaw_rate,
                                                 std::uint8_t target_system,
                                                 std::uint8_t target_component,
                                                 std::uint32_t time_boot_ms);
};

using Message =
    std::variant<Heartbeat, Attitude, LocalPositionNed, CommandLong, SetPositionTargetLocalNed>;

/// The name of a message this codec knows (HEARTBEAT, ...), or "" for another id.
std::string message_name(std::uint32_t msgid);

/// A frame as received: its header and the decoded message.
struct Frame {
  std::uint8_t seq = 0, sysid = 0, compid = 0;
  std::uint32_t msgid = 0;
  bool signed_frame = false;
  Message message;
};

/// Frames messages as one system and component, counting seq from 0 (wrapping at 256).
class Encoder {
 public:
  Encoder(std::uint8_t sysid, std::uint8_t compid) : sysid_(sysid), compid_(compid) {}
  /// Appends the frame of `m` to `out`.
  void encode(const Message& m, std::vector<std::uint8_t>& out);
  std::uint8_t next_seq() const { return seq_; }

 private:
  std::uint8_t sysid_, compid_, seq_ = 0;
};

/// What a parser has seen so far.
struct ParserStats {
  std::uint64_t frames = 0;         ///< good frames of known messages, delivered
  std::uint64_t bad_crc = 0;        ///< frames of a known message whose checksum failed
  std::uint64_t unknown = 0;        ///< frames of a message id this codec does not know
  std::uint64_t bad_flags = 0;      ///< frames with an incompat flag other than signing
  std::uint64_t skipped_bytes = 0;  ///< bytes dropped while looking for a frame start
};

/// Reads a byte stream that may hold garbage, truncated frames and corrupt frames between
/// good ones: a good frame is delivered whatever came before it. On a bad checksum, an
/// unknown message id or unknown flags only the start byte is dropped and the search goes
/// on from the next byte, so a frame that a bad one seemed to cover is not lost.
class Parser {
 public:
  using Sink = std::function<void(const Frame&)>;
  /// Adds `bytes` and delivers every complete good frame to `sink`, in order. Bytes of a
  /// frame not complete yet are kept for the next call.
  void feed(std::span<const std::uint8_t> bytes, const Sink& sink);
  /// The stream ended: what is left is a truncated frame or garbage, and is counted.
  void finish();
  const ParserStats& stats() const { return stats_; }
  std::size_t pending() const { return buf_.size() - at_; }

 private:
  std::vector<std::uint8_t> buf_;
  std::size_t at_ = 0;
  ParserStats stats_;
};

}  // namespace kestrel::mavlink
