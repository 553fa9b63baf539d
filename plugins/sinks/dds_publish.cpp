#include <kestrel/clock.hpp>
#include <kestrel/dds/dds.hpp>
#include <kestrel/dds/linger.hpp>
#include <kestrel/plugin.hpp>
#include <memory>
#include <optional>

namespace {

namespace dds = kestrel::dds;

// The drone/ground split of both studies: the AR.Drone streams its camera to a PC and takes
// velocity commands back through ROS; the thesis's Jetson talks to a ground station. Over DDS
// as ROS 2 puts it on the wire, so a Kestrel graph and a ROS 2 system see each other's topics.
class DdsPublish final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Publishes its input on a DDS topic as ROS 2 does (topic rt/<topic>, type\n"
        "<pkg>::msg::dds_::<Msg>_, XCDR1) over Cyclone DDS: an Image as sensor_msgs/msg/Image, a\n"
        "VelocitySetpoint as geometry_msgs/msg/Twist or TwistStamped (REP 103 axes: x forward,\n"
        "y left, z up, yaw counter-clockwise), Detections as vision_msgs/msg/Detection2DArray.\n"
        "The packet's capture time goes in header.stamp (wall clock) and its sequence number\n"
        "in header.frame_id as \"<frame_id>#<seq>\", so a Kestrel subscriber keeps both and\n"
        "the latency spans processes (Twist has no header: they are lost). Wire the input the\n"
        "message names. QoS: policy block is reliable and keep-all (past Cyclone's WhcHigh\n"
        "bytes unacknowledged a write waits up to max_block_s, then the sample is dropped\n"
        "and counted); latest is best effort, keep-last 1. wait_readers holds the first write\n"
        "until that many subscribers match (up to wait_readers_s), so a closed loop does not\n"
        "run ahead of its far end. batch packs the samples of packets that wait in the input\n"
        "queue into one message (Cyclone DDS's write batching, set per writer here): a sample\n"
        "goes out at once when no packet waits behind it, else with the write of the one that\n"
        "waits (or at once, if that call fails). So only a node that falls behind (under the\n"
        "pipelined or pool executor, or behind a node that emits several packets a call)\n"
        "sends several per datagram that way. With nothing queued, linger_us bounds a wait\n"
        "instead: while writes come less than half of it apart (a stream faster than 2 kHz\n"
        "at the default 1000), a sample may wait up to linger_us for the next ones to share\n"
        "its message: a later write sends it (the message is full, or the hold is half that\n"
        "old), or once the writes stop, a thread of the node's own, asleep while they go on (its\n"
        "CPU is not in the node's). A slower stream sends each sample at once. 0 holds\n"
        "nothing that is not queued.\n"
        "Metrics: samples, bytes (XCDR1), dropped, batched (samples written and held for the\n"
        "next one's message, a queued one), lingered (held for the linger), linger_flushes\n"
        "(sends at a linger period's end), readers, deadline_missed, incompatible_qos.\n"
        "  {\"id\": \"out\", \"type\": \"dds_publish\", \"inputs\": {\"image\": \"slice.mask\"},\n"
        "   \"params\": {\"topic\": \"drone/mask\", \"message\": \"sensor_msgs/msg/Image\"}}");
    s.input<kestrel::Image>("image").optional().doc("for sensor_msgs/msg/Image");
    s.input<kestrel::VelocitySetpoint>("velocity")
        .optional()
        .doc("for geometry_msgs/msg/Twist and TwistStamped");
    s.input<kestrel::Detections>("detections")
        .optional()
        .doc("for vision_msgs/msg/Detection2DArray");
    dds::describe_link(s);
    s.param<std::string>("frame_id", "", "header.frame_id before '#seq'; empty: the node id");
    s.param<int>("wait_readers", 0, "subscribers to wait for before the first write")
        .range(0, 1000);
    s.param<double>("wait_readers_s", 30.0, "longest wait for them").range(0, 86400);
    s.param<double>("max_block_s", 10.0, "longest a write waits for room (policy block)")
        .range(0, 3600);
    s.param<bool>("batch", true, "pack samples of queued packets into one message");
    s.param<double>("linger_us", 1000.0,
                    "with batch, while writes come faster than every linger_us / 2, hold a "
                    "sample up to this long for the next ones to share its message; 0: never")
        .range(0, 1e6);
  }
  void configure(const kestrel::Params& p) override {
    link_ = dds::read_link(p);
    link_.qos.max_block_s = p.get<double>("max_block_s");
    link_.qos.batch = p.get<bool>("batch");
    linger_ns_ = static_cast<std::int64_t>(p.get<double>("linger_us") * 1e3);
    frame_ = p.get<std::string>("frame_id");
    wait_readers_ = p.get<int>("wait_readers");
    wait_readers_s_ = p.get<double>("wait_readers_s");
  }
  void start() override {
    if (frame_.empty()) frame_ = context().node_id();
    topic_.emplace(link_);
    writer_ = topic_->endpoint(link_.qos, dds::End::kWriter);
    waited_ = wait_readers_ == 0;
    if (link_.qos.batch && linger_ns_ > 0) {
      linger_ = std::make_unique<dds::Linger>(std::chrono::nanoseconds(linger_ns_),
                                              [w = writer_] { dds_write_flush(w); });
    }
  }
  void process(kestrel::Context& ctx) override {
    if (!waited_) wait_for_readers();
    std::size_t bytes = 0;
    dds_return_t rc = DDS_RETCODE_OK;
    try {
      rc = write(ctx, bytes);
    } catch (...) {
      if (link_.qos.batch) dds_write_flush(writer_);  // what earlier calls held goes now
      throw;
    }
    // A batching writer holds the sample while packets wait behind it: the next ones join
    // it in the message. The last one sends what the message holds, unless writes come so
    // fast that the next is expected within the linger, whose thread then sends it.
    if (link_.qos.batch) {
      if (rc == DDS_RETCODE_OK && ctx.queued() > 0) {
        ++batched_;
      } else if (rc == DDS_RETCODE_OK && linger_ &&
                 linger_->hold(dds::Linger::Clock::now())) {
        ++lingered_;
      } else {
        dds_write_flush(writer_);
      }
    }
    if (rc == DDS_RETCODE_OK) {
      ++samples_;
      bytes_ += bytes;
    } else {
      // A full reliable queue past max_block_s (a stalled subscriber), or the writer gone.
      if (dropped_++ % 100 == 0) {
        ctx.log().warn("write to '" + link_.topic + "' failed: " + dds::retcode(rc) +
                       "; the sample is dropped (" + std::to_string(dropped_) + " so far)");
      }
    }
    // The metrics are totals: every 50 ms at most, and at stop.
    const std::int64_t now = kestrel::now_ns();
    if (now - published_ns_ >= dds::kMetricsPeriodNs) {
      publish(ctx);
      published_ns_ = now;
    }
  }
  void stop() override {
    // End of stream drains: what a reliable reader has not acknowledged yet (a sample the
    // link lost, waiting for its repair) goes before the writer, whose end tells the far
    // side to drop what it still waits for.
    if (linger_) linger_flushes_ = linger_->flushes();
    linger_.reset();  // its thread flushes no more
    if (writer_ > 0) dds_write_flush(writer_);  // a batch held for packets an abort dropped
    if (writer_ > 0 && link_.qos.reliable) {
      dds_return_t rc = dds_wait_for_acks(writer_, DDS_SECS(kDrainS));
      if (rc != DDS_RETCODE_OK) {
        context().log().warn("'" + link_.topic + "': not every sample was acknowledged within " +
                             std::to_string(kDrainS) + " s of the end (" + dds::retcode(rc) +
                             ")");
      }
    }
    publish(context());
    if (writer_ > 0) dds_delete(writer_);
    writer_ = 0;
    topic_.reset();
  }

 private:
  // Converts the input and writes it; the XCDR1 size in `bytes`.
  dds_return_t write(kestrel::Context& ctx, std::size_t& bytes) {
    switch (link_.message) {
      case dds::Message::kImage: {
        auto in = need<kestrel::Image>(ctx);
        sensor_msgs_msg_dds__Image_ m{};
        dds::write_header(ctx.header(), frame_, frame_id_, m.header);
        dds::to_ros(*in, m, scratch_);
        bytes = dds::wire_size(m);
        return dds_write(writer_, &m);
      }
      case dds::Message::kTwist: {
        auto in = need<kestrel::VelocitySetpoint>(ctx);
        geometry_msgs_msg_dds__Twist_ m{};
        dds::to_ros(*in, m);
        bytes = dds::wire_size(m);
        return dds_write(writer_, &m);
      }
      case dds::Message::kTwistStamped: {
        auto in = need<kestrel::VelocitySetpoint>(ctx);
        geometry_msgs_msg_dds__TwistStamped_ m{};
        dds::write_header(ctx.header(), frame_, frame_id_, m.header);
        dds::to_ros(*in, m.twist);
        bytes = dds::wire_size(m);
        return dds_write(writer_, &m);
      }
      case dds::Message::kDetections: {
        auto in = need<kestrel::Detections>(ctx);
        vision_msgs_msg_dds__Detection2DArray_ m{};
        std_msgs_msg_dds__Header_ h{};
        dds::write_header(ctx.header(), frame_, frame_id_, h);
        dds::to_ros(*in, h, detections_, m);
        bytes = dds::wire_size(m);
        return dds_write(writer_, &m);
      }
    }
    return DDS_RETCODE_BAD_PARAMETER;  // not reached: every message is handled above
  }
  template <class T>
  std::shared_ptr<const T> need(kestrel::Context& ctx) {
    auto in = ctx.input<T>(dds::port_of(link_.message));
    if (!in) {
      throw kestrel::Error(
          kestrel::ErrorCode::kNode,
          "publishes " + dds::message_names()[static_cast<std::size_t>(link_.message)] +
              " from input '" + std::string(dds::port_of(link_.message)) +
              "', which got no packet: wire that input");
    }
    return in;
  }
  void wait_for_readers() {
    waited_ = true;
    const std::int64_t until =
        kestrel::now_ns() + static_cast<std::int64_t>(wait_readers_s_ * 1e9);
    dds_set_status_mask(writer_, DDS_PUBLICATION_MATCHED_STATUS);
    dds_entity_t ws = dds_create_waitset(topic_->participant());
    dds_waitset_attach(ws, writer_, writer_);
    for (;;) {
      dds_publication_matched_status_t st{};
      dds_get_publication_matched_status(writer_, &st);
      if (static_cast<int>(st.current_count) >= wait_readers_) break;
      const std::int64_t left = until - kestrel::now_ns();
      if (left <= 0) {
        context().log().warn("'" + link_.topic + "': " + std::to_string(st.current_count) +
                             " of " + std::to_string(wait_readers_) + " subscribers after " +
                             std::to_string(wait_readers_s_) + " s; writing anyway");
        break;
      }
      dds_waitset_wait(ws, nullptr, 0, std::min<std::int64_t>(left, DDS_MSECS(100)));
    }
    dds_delete(ws);
  }
  void publish(kestrel::Context& ctx) {
    dds_publication_matched_status_t m{};
    dds_get_publication_matched_status(writer_, &m);
    dds_offered_deadline_missed_status_t d{};
    dds_get_offered_deadline_missed_status(writer_, &d);
    deadline_missed_ += d.total_count_change;
    dds_offered_incompatible_qos_status_t iq{};
    dds_get_offered_incompatible_qos_status(writer_, &iq);
    if (iq.total_count > incompatible_) {
      ctx.log().warn("'" + link_.topic + "': a reader with incompatible QoS (policy id " +
                     std::to_string(iq.last_policy_id) + ") is not matched");
    }
    incompatible_ = iq.total_count;
    ctx.metric("samples", samples_);
    ctx.metric("bytes", bytes_);
    ctx.metric("dropped", dropped_);
    ctx.metric("batched", batched_);
    ctx.metric("lingered", lingered_);
    ctx.metric("linger_flushes", linger_ ? linger_->flushes() : linger_flushes_);
    ctx.metric("readers", m.current_count);
    ctx.metric("deadline_missed", deadline_missed_);
    ctx.metric("incompatible_qos", incompatible_);
  }

  static constexpr int kDrainS = 5;  // longest wait for the acknowledgements at the end
  dds::Link link_;
  std::int64_t published_ns_ = 0;
  std::string frame_, frame_id_;
  int wait_readers_ = 0;
  double wait_readers_s_ = 0;
  bool waited_ = true;
  std::optional<dds::Topic> topic_;
  dds_entity_t writer_ = 0;
  cv::Mat scratch_;
  dds::DetectionsStorage detections_;
  std::int64_t linger_ns_ = 0;
  std::unique_ptr<dds::Linger> linger_;  // made in start() when batch and linger_us > 0
  std::uint64_t samples_ = 0, bytes_ = 0, dropped_ = 0, deadline_missed_ = 0, batched_ = 0;
  std::uint64_t lingered_ = 0, linger_flushes_ = 0;
  std::uint32_t incompatible_ = 0;
};

}  // namespace

KESTREL_NODE(DdsPublish, "dds_publish");
