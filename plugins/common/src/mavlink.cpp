#include "kestrel/link/mavlink.hpp"

#include <algorithm>
#include <bit>
#include <cstring>

namespace kestrel::mavlink {

namespace {

// Payload fields in wire order, little endian, whatever the host's byte order.
class Out {
 public:
  explicit Out(std::uint8_t* p) : p_(p) {}
  Out& u8(std::uint8_t v) {
    *p_++ = v;
    return *this;
  }
  Out& u16(std::uint16_t v) { return u8(std::uint8_t(v)).u8(std::uint8_t(v >> 8)); }
  Out& u32(std::uint32_t v) { return u16(std::uint16_t(v)).u16(std::uint16_t(v >> 16)); }
  Out& f32(float v) { return u32(std::bit_cast<std::uint32_t>(v)); }

 private:
  std::uint8_t* p_;
};

class In {
 public:
  explicit In(const std::uint8_t* p) : p_(p) {}
  std::uint8_t u8() { return *p_++; }
  std::uint16_t u16() {
    std::uint16_t lo = u8();
    return std::uint16_t(lo | std::uint16_t(u8()) << 8);
  }
  std::uint32_t u32() {
    std::uint32_t lo = u16();
    return lo | std::uint32_t(u16()) << 16;
  }
  float f32() { return std::bit_cast<float>(u32()); }

 private:
  const std::uint8_t* p_;
};

// Per message: its full payload length, its CRC_EXTRA (the checksum of its name and field
// types and names, as mavgen computes it) and its fields in wire order.
template <class M>
struct Wire;

template <>
struct Wire<Heartbeat> {
  static constexpr std::uint8_t kLen = 9, kCrcExtra = 50;
  static void put(const Heartbeat& m, Out o) {
    o.u32(m.custom_mode)
        .u8(m.type)
        .u8(m.autopilot)
        .u8(m.base_mode)
        .u8(m.system_status)
        .u8(m.mavlink_version);
  }
  static void get(Heartbeat& m, In i) {
    m.custom_mode = i.u32();
    m.type = i.u8();
    m.autopilot = i.u8();
    m.base_mode = i.u8();
    m.system_status = i.u8();
    m.mavlink_version = i.u8();
  }
};

template <>
struct Wire<Attitude> {
  static constexpr std::uint8_t kLen = 28, kCrcExtra = 39;
  static void put(const Attitude& m, Out o) {
    o.u32(m.time_boot_ms)
        .f32(m.roll)
        .f32(m.pitch)
        .f32(m.yaw)
        .f32(m.rollspeed)
        .f32(m.pitchspeed)
        .f32(m.yawspeed);
  }
  static void get(Attitude& m, In i) {
    m.time_boot_ms = i.u32();
    for (float* f : {&m.roll, &m.pitch, &m.yaw, &m.rollspeed, &m.pitchspeed, &m.yawspeed})
      *f = i.f32();
  }
};

template <>
struct Wire<LocalPositionNed> {
  static constexpr std::uint8_t kLen = 28, kCrcExtra = 185;
  static void put(const LocalPositionNed& m, Out o) {
    o.u32(m.time_boot_ms).f32(m.x).f32(m.y).f32(m.z).f32(m.vx).f32(m.vy).f32(m.vz);
  }
  static void get(LocalPositionNed& m, In i) {
    m.time_boot_ms = i.u32();
    for (float* f : {&m.x, &m.y, &m.z, &m.vx, &m.vy, &m.vz}) *f = i.f32();
  }
};

template <>
struct Wire<CommandLong> {
  static constexpr std::uint8_t kLen = 33, kCrcExtra = 152;
  static void put(const CommandLong& m, Out o) {
    for (float p : m.param) o.f32(p);
    o.u16(m.command).u8(m.target_system).u8(m.target_component).u8(m.confirmation);
  }
  static void get(CommandLong& m, In i) {
    for (float& p : m.param) p = i.f32();
    m.command = i.u16();
    m.target_system = i.u8();
    m.target_component = i.u8();
    m.confirmation = i.u8();
  }
};

template <>
struct Wire<SetPositionTargetLocalNed> {
  static constexpr std::uint8_t kLen = 53, kCrcExtra = 143;
  static void put(const SetPositionTargetLocalNed& m, Out o) {
    o.u32(m.time_boot_ms);
    for (float f : {m.x, m.y, m.z, m.vx, m.vy, m.vz, m.afx, m.afy, m.afz, m.yaw, m.yaw_rate})
      o.f32(f);
    o.u16(m.type_mask).u8(m.target_system).u8(m.target_component).u8(m.coordinate_frame);
  }
  static void get(SetPositionTargetLocalNed& m, In i) {
    m.time_boot_ms = i.u32();
    for (float* f :
         {&m.x, &m.y, &m.z, &m.vx, &m.vy, &m.vz, &m.afx, &m.afy, &m.afz, &m.yaw, &m.yaw_rate})
      *f = i.f32();
    m.type_mask = i.u16();
    m.target_system = i.u8();
    m.target_component = i.u8();
    m.coordinate_frame = i.u8();
  }
};

struct Known {
  std::uint8_t len = 0, crc_extra = 0;
  const char* name = "";
  void (*decode)(const std::uint8_t* payload, Message& out) = nullptr;
};

template <class M>
Known known(const char* name) {
  return {Wire<M>::kLen, Wire<M>::kCrcExtra, name, [](const std::uint8_t* p, Message& out) {
            M m;
            Wire<M>::get(m, In(p));
            out = m;
          }};
}

const Known* lookup(std::uint32_t msgid) {
  static const Known kHeartbeat = known<Heartbeat>("HEARTBEAT");
  static const Known kAttitude = known<Attitude>("ATTITUDE");
  static const Known kLocal = known<LocalPositionNed>("LOCAL_POSITION_NED");
  static const Known kCommand = known<CommandLong>("COMMAND_LONG");
  static const Known kTarget = known<SetPositionTargetLocalNed>("SET_POSITION_TARGET_LOCAL_NED");
  switch (msgid) {
    case Heartbeat::kId:
      return &kHeartbeat;
    case Attitude::kId:
      return &kAttitude;
    case LocalPositionNed::kId:
      return &kLocal;
    case CommandLong::kId:
      return &kCommand;
    case SetPositionTargetLocalNed::kId:
      return &kTarget;
    default:
      return nullptr;
  }
}

}  // namespace

std::uint16_t crc_x25(std::span<const std::uint8_t> bytes, std::uint16_t crc) {
  for (std::uint8_t b : bytes) {
    std::uint8_t tmp = b ^ std::uint8_t(crc & 0xFF);
    tmp ^= std::uint8_t(tmp << 4);
    crc = std::uint16_t((crc >> 8) ^ (std::uint16_t(tmp) << 8) ^ (std::uint16_t(tmp) << 3) ^
                        (tmp >> 4));
  }
  return crc;
}

SetPositionTargetLocalNed SetPositionTargetLocalNed::body_velocity(float vx, float vy, float vz,
                                                                   float yaw_rate,
                                                                   std::uint8_t target_system,
                                                                   std::uint8_t target_component,
                                                                   std::uint32_t time_boot_ms) {
  SetPositionTargetLocalNed m;
  m.time_boot_ms = time_boot_ms;
  m.vx = vx;
  m.vy = vy;
  m.vz = vz;
  m.yaw_rate = yaw_rate;
  m.type_mask = kVelocityAndYawRate;
  m.target_system = target_system;
  m.target_component = target_component;
  m.coordinate_frame = kFrameBodyNed;
  return m;
}

std::string message_name(std::uint32_t msgid) {
  const Known* k = lookup(msgid);
  return k ? k->name : "";
}

void Encoder::encode(const Message& m, std::vector<std::uint8_t>& out) {
  std::visit(
      [&](const auto& msg) {
        using M = std::decay_t<decltype(msg)>;
        const std::size_t start = out.size();
        out.resize(start + kHeaderLen + Wire<M>::kLen + 2);
        std::uint8_t* f = out.data() + start;
        std::uint8_t* payload = f + kHeaderLen;
        Wire<M>::put(msg, Out(payload));
        // v2 trims trailing zero bytes from the payload, keeping at least one.
        std::size_t len = Wire<M>::kLen;
        while (len > 1 && payload[len - 1] == 0) --len;
        Out(f)
            .u8(kStx)
            .u8(std::uint8_t(len))
            .u8(0)
            .u8(0)
            .u8(seq_++)
            .u8(sysid_)
            .u8(compid_)
            .u8(std::uint8_t(M::kId))
            .u8(std::uint8_t(M::kId >> 8))
            .u8(std::uint8_t(M::kId >> 16));
        std::uint16_t crc = crc_x25({f + 1, kHeaderLen - 1 + len});
        const std::uint8_t extra = Wire<M>::kCrcExtra;
        crc = crc_x25({&extra, 1}, crc);
        Out(payload + len).u16(crc);
        out.resize(start + kHeaderLen + len + 2);
      },
      m);
}

void Parser::feed(std::span<const std::uint8_t> bytes, const Sink& sink) {
  // Consumed bytes are dropped once they are most of the buffer, not at every call.
  if (at_ > 0 && at_ >= buf_.size() / 2) {
    buf_.erase(buf_.begin(), buf_.begin() + static_cast<std::ptrdiff_t>(at_));
    at_ = 0;
  }
  buf_.insert(buf_.end(), bytes.begin(), bytes.end());
  std::uint8_t payload[255];
  for (;;) {
    auto stx = std::find(buf_.begin() + static_cast<std::ptrdiff_t>(at_), buf_.end(), kStx);
    const std::size_t s = static_cast<std::size_t>(stx - buf_.begin());
    stats_.skipped_bytes += s - at_;
    at_ = s;
    if (buf_.size() - at_ < kHeaderLen) return;  // wait for the header
    const std::uint8_t* f = buf_.data() + at_;
    const std::uint8_t len = f[1], incompat = f[2];
    const bool signed_frame = incompat & kIflagSigned;
    const std::size_t total = kHeaderLen + len + 2 + (signed_frame ? kSignatureLen : 0);
    auto drop_start = [&](std::uint64_t& counter) {
      ++counter;
      ++at_;
      ++stats_.skipped_bytes;
    };
    if (incompat & ~kIflagSigned) {
      drop_start(stats_.bad_flags);
      continue;
    }
    const std::uint32_t msgid = f[7] | std::uint32_t(f[8]) << 8 | std::uint32_t(f[9]) << 16;
    const Known* k = lookup(msgid);
    if (!k) {
      drop_start(stats_.unknown);
      continue;
    }
    if (buf_.size() - at_ < total) return;  // wait for the rest of the frame
    std::uint16_t crc = crc_x25({f + 1, kHeaderLen - 1 + len});
    crc = crc_x25({&k->crc_extra, 1}, crc);
    const std::uint16_t wire = std::uint16_t(f[kHeaderLen + len] | f[kHeaderLen + len + 1] << 8);
    if (crc != wire) {
      drop_start(stats_.bad_crc);
      continue;
    }
    // A trimmed payload is zero-filled to the message's length; a longer one (a sender with
    // newer extension fields) is read as far as this codec knows it.
    std::memset(payload, 0, sizeof payload);
    std::memcpy(payload, f + kHeaderLen, len);
    Frame frame;
    frame.seq = f[4];
    frame.sysid = f[5];
    frame.compid = f[6];
    frame.msgid = msgid;
    frame.signed_frame = signed_frame;
    k->decode(payload, frame.message);
    at_ += total;
    ++stats_.frames;
    sink(frame);
  }
}

void Parser::finish() {
  stats_.skipped_bytes += buf_.size() - at_;
  buf_.clear();
  at_ = 0;
}

}  // namespace kestrel::mavlink
