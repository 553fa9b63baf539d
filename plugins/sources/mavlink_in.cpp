#include <array>
#include <chrono>
#include <kestrel/clock.hpp>
#include <kestrel/link/endpoint.hpp>
#include <kestrel/link/mavlink.hpp>
#include <kestrel/plugin.hpp>
#include <optional>

namespace {

namespace mav = kestrel::mavlink;

// Thesis ch. 3: the roll and pitch the flight controller reports erect the camera's image
// (eq. 3.7) for landmark odometry. PX4's SITL sends its telemetry to UDP port 14540 (the
// offboard API's port), a Pixhawk on a serial line to the companion's tty.
class MavlinkIn final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Reads MAVLink v2 from a flight controller and emits its attitude: each tick, the\n"
        "newest ATTITUDE received since the last (roll, pitch, yaw in rad), stamped with the\n"
        "time it arrived; if none has come, it waits up to wait_s for one and emits nothing\n"
        "when none comes. Bad frames are dropped and counted. `endpoint`: udpin:PORT (0: a\n"
        "free port, the metric local_port), udp:HOST:PORT or serial:PATH[:BAUD].\n"
        "Metrics: attitudes, heartbeats, frames, bad_crc, unknown, skipped_bytes, local_port.\n"
        "  {\"id\": \"fc\", \"type\": \"mavlink_in\", \"params\": {\"endpoint\": "
        "\"udpin:14540\"}}");
    s.output<kestrel::Attitude>("attitude").doc("roll, pitch, yaw of the vehicle, rad");
    s.param("endpoint", "udpin:14540", "udpin:PORT, udp:HOST:PORT or serial:PATH[:BAUD]");
    s.param<int>("from_sysid", 0, "only this system's messages; 0: any").range(0, 255);
    s.param<double>("wait_s", 1.0, "longest wait for an attitude in one tick").range(0, 60);
    s.param<double>("idle_end_s", 0.0, "end the stream after this long without one; 0: never")
        .range(0, 86400);
    s.param<int>("count", 0, "attitudes to emit before the stream ends; 0: no limit")
        .range(0, 1 << 30);
  }
  void configure(const kestrel::Params& p) override {
    endpoint_spec_ = p.get<std::string>("endpoint");
    from_sysid_ = p.get<int>("from_sysid");
    wait_ns_ = static_cast<std::int64_t>(p.get<double>("wait_s") * 1e9);
    idle_end_ns_ = static_cast<std::int64_t>(p.get<double>("idle_end_s") * 1e9);
    count_ = p.get<int>("count");
  }
  void start() override {
    endpoint_.emplace(endpoint_spec_);
    last_seen_ns_ = kestrel::now_ns();
  }
  void process(kestrel::Context& ctx) override {
    const std::int64_t deadline = kestrel::now_ns() + wait_ns_;
    auto read = [&](std::chrono::milliseconds timeout) {
      std::size_t n = endpoint_->receive(buf_, timeout);
      if (n > 0) parser_.feed({buf_.data(), n}, [&](const mav::Frame& f) { take(f); });
      return n;
    };
    for (;;) {
      // What is there already, a bounded amount (a flood must not hold the tick), then a
      // wait for more while no attitude has come.
      for (int k = 0; k < kDrainPerTick && read(std::chrono::milliseconds(0)) > 0; ++k) {
      }
      const std::int64_t left = deadline - kestrel::now_ns();
      if (newest_ || left <= 0) break;
      read(std::chrono::milliseconds((left + 999'999) / 1'000'000));
    }
    publish(ctx);
    if (newest_) {
      ctx.set_capture_ns(newest_at_ns_);
      ctx.emit("attitude", kestrel::Attitude{newest_->roll, newest_->pitch, newest_->yaw});
      newest_.reset();
      last_seen_ns_ = newest_at_ns_;
      if (count_ > 0 && ++emitted_ >= count_) ctx.end_of_stream();
    } else if (idle_end_ns_ > 0 && kestrel::now_ns() - last_seen_ns_ >= idle_end_ns_) {
      context().log().warn("no ATTITUDE for " + std::to_string(idle_end_ns_ / 1'000'000) +
                           " ms from " + endpoint_spec_ + ": the stream ends");
      ctx.end_of_stream();
    }
  }
  void stop() override { endpoint_.reset(); }

 private:
  void take(const mav::Frame& f) {
    if (from_sysid_ > 0 && f.sysid != from_sysid_) return;
    if (const auto* a = std::get_if<mav::Attitude>(&f.message)) {
      newest_ = *a;
      newest_at_ns_ = kestrel::now_ns();
      ++attitudes_;
    } else if (std::holds_alternative<mav::Heartbeat>(f.message)) {
      ++heartbeats_;
    }
  }
  void publish(kestrel::Context& ctx) {
    const mav::ParserStats& s = parser_.stats();
    ctx.metric("attitudes", attitudes_);
    ctx.metric("heartbeats", heartbeats_);
    ctx.metric("frames", s.frames);
    ctx.metric("bad_crc", s.bad_crc);
    ctx.metric("unknown", s.unknown);
    ctx.metric("skipped_bytes", s.skipped_bytes);
    ctx.metric("local_port", endpoint_->local_port());
  }

  static constexpr int kDrainPerTick = 256;  // datagrams (or reads of a tty)
  std::string endpoint_spec_;
  int from_sysid_ = 0, count_ = 0, emitted_ = 0;
  std::int64_t wait_ns_ = 0, idle_end_ns_ = 0, last_seen_ns_ = 0, newest_at_ns_ = 0;
  std::optional<kestrel::link::Endpoint> endpoint_;
  mav::Parser parser_;
  std::array<std::uint8_t, 2048> buf_{};
  std::optional<mav::Attitude> newest_;
  std::uint64_t attitudes_ = 0, heartbeats_ = 0;
};

}  // namespace

KESTREL_NODE(MavlinkIn, "mavlink_in");
