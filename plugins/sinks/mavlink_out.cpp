#include <chrono>
#include <condition_variable>
#include <kestrel/link/endpoint.hpp>
#include <kestrel/link/mavlink.hpp>
#include <kestrel/plugin.hpp>
#include <mutex>
#include <optional>
#include <thread>

namespace {

namespace mav = kestrel::mavlink;
using Clock = std::chrono::steady_clock;

// Thesis ch. 3: the companion computer flies the vehicle through the flight controller
// (Pixhawk) with body-frame velocity and yaw-rate setpoints over MAVLink. PX4's offboard mode
// takes MAV_FRAME_BODY_NED (8) with a velocity mask and wants the stream above 2 Hz;
// ArduPilot's guided mode stops the vehicle 3 s after the last command.
class MavlinkOut final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Sends each VelocitySetpoint to a flight controller as a MAVLink v2\n"
        "SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_BODY_NED with velocity and yaw rate\n"
        "used and position, acceleration and yaw ignored (type_mask 0x05C7), and a HEARTBEAT\n"
        "of an onboard controller (MAV_TYPE 18, MAV_AUTOPILOT_INVALID) at heartbeat_hz from\n"
        "its own thread, whether commands flow or not. `endpoint`: udp:HOST:PORT or\n"
        "serial:PATH[:BAUD] (PX4's SITL takes an offboard companion's commands on UDP port\n"
        "14580). Metrics: sent (setpoints), heartbeats.\n"
        "  {\"id\": \"fc\", \"type\": \"mavlink_out\", \"inputs\": {\"velocity\": "
        "\"cmd.velocity\"},\n"
        "   \"params\": {\"endpoint\": \"udp:127.0.0.1:14580\"}}");
    s.input<kestrel::VelocitySetpoint>("velocity")
        .doc("body frame: forward, right, down; yaw rate");
    s.param("endpoint", "udp:127.0.0.1:14580", "udp:HOST:PORT or serial:PATH[:BAUD]");
    s.param<int>("sysid", 1, "this system's id (the vehicle's, by convention)").range(1, 255);
    s.param<int>("compid", mav::kCompOnboardComputer, "this component's id (191: onboard computer)")
        .range(1, 255);
    s.param<int>("target_system", 1, "the flight controller's system id").range(0, 255);
    s.param<int>("target_component", 1, "the flight controller's component id").range(0, 255);
    s.param<double>("heartbeat_hz", 1.0, "HEARTBEAT rate; 0: none").range(0, 50);
  }
  void configure(const kestrel::Params& p) override {
    endpoint_spec_ = p.get<std::string>("endpoint");
    sysid_ = static_cast<std::uint8_t>(p.get<int>("sysid"));
    compid_ = static_cast<std::uint8_t>(p.get<int>("compid"));
    target_system_ = static_cast<std::uint8_t>(p.get<int>("target_system"));
    target_component_ = static_cast<std::uint8_t>(p.get<int>("target_component"));
    heartbeat_hz_ = p.get<double>("heartbeat_hz");
  }
  void start() override {
    // A udpin endpoint answers whoever spoke to it last: a sink that never reads would never
    // learn whom to send to.
    if (endpoint_spec_.starts_with("udpin:"))
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           "endpoint '" + endpoint_spec_ +
                               "': mavlink_out sends; use udp:HOST:PORT or serial:PATH[:BAUD]");
    endpoint_.emplace(endpoint_spec_);
    encoder_.emplace(sysid_, compid_);
    frame_.reserve(64);
    t0_ = Clock::now();
    stopping_ = false;
    if (heartbeat_hz_ > 0) heartbeat_ = std::thread([this] { beat(); });
  }
  void process(kestrel::Context& ctx) override {
    auto v = ctx.input<kestrel::VelocitySetpoint>("velocity");
    const auto ms = std::chrono::duration_cast<std::chrono::milliseconds>(Clock::now() - t0_);
    auto m = mav::SetPositionTargetLocalNed::body_velocity(
        float(v->vx), float(v->vy), float(v->vz), float(v->yaw_rate), target_system_,
        target_component_, static_cast<std::uint32_t>(ms.count()));
    {
      std::lock_guard lock(mu_);
      send(m);
    }
    ctx.metric("sent", ++sent_);
    ctx.metric("heartbeats", heartbeats_.load(std::memory_order_relaxed));
  }
  void stop() override {
    {
      std::lock_guard lock(mu_);
      stopping_ = true;
    }
    wake_.notify_all();
    if (heartbeat_.joinable()) heartbeat_.join();
    endpoint_.reset();
  }
  ~MavlinkOut() override {
    if (heartbeat_.joinable()) stop();
  }

 private:
  // Under mu_: one frame at a time on the endpoint, and the encoder's seq in sending order.
  bool send(const mav::Message& m) {
    frame_.clear();
    encoder_->encode(m, frame_);
    return endpoint_->send(frame_);
  }
  void beat() {
    const auto period = std::chrono::duration<double>(1.0 / heartbeat_hz_);
    auto next = Clock::now();
    std::unique_lock lock(mu_);
    while (!stopping_) {
      try {
        if (send(mav::Heartbeat::companion())) heartbeats_.fetch_add(1, std::memory_order_relaxed);
      } catch (const std::exception& e) {
        context().log().warn(std::string("heartbeat not sent: ") + e.what());
      }
      // The next beat one period on, or now if the last send was late: no burst to catch up.
      next = std::max(next + std::chrono::duration_cast<Clock::duration>(period), Clock::now());
      wake_.wait_until(lock, next, [this] { return stopping_; });
    }
  }

  std::string endpoint_spec_;
  std::uint8_t sysid_ = 1, compid_ = 191, target_system_ = 1, target_component_ = 1;
  double heartbeat_hz_ = 1;
  std::optional<kestrel::link::Endpoint> endpoint_;
  std::optional<mav::Encoder> encoder_;
  std::vector<std::uint8_t> frame_;
  Clock::time_point t0_;
  std::mutex mu_;
  std::condition_variable wake_;
  bool stopping_ = false;
  std::thread heartbeat_;
  std::uint64_t sent_ = 0;
  std::atomic<std::uint64_t> heartbeats_{0};
};

}  // namespace

KESTREL_NODE(MavlinkOut, "mavlink_out");
