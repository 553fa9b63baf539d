#include <kestrel/clock.hpp>
#include <kestrel/dds/dds.hpp>
#include <kestrel/dds/inbox.hpp>
#include <kestrel/plugin.hpp>
#include <atomic>
#include <chrono>
#include <memory>
#include <mutex>
#include <optional>

namespace {

namespace dds = kestrel::dds;

// The far end of dds_publish, or of any ROS 2 publisher of these messages.
class DdsSubscribe final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Takes samples from a DDS topic as ROS 2 puts them on the wire (topic rt/<topic>,\n"
        "type <pkg>::msg::dds_::<Msg>_, XCDR1) over Cyclone DDS and emits one per tick on the\n"
        "port of its message: image (sensor_msgs/msg/Image), velocity (geometry_msgs/msg/\n"
        "Twist or TwistStamped, REP 103 axes turned into Kestrel's forward, right, down) or\n"
        "detections (vision_msgs/msg/Detection2DArray; frame size from frame_width and\n"
        "frame_height). A header whose frame_id ends \"#<seq>\" (a Kestrel publisher) gives\n"
        "the packet its sequence number and capture time, so latency spans processes; other\n"
        "samples are numbered here and stamped with header.stamp. Samples are taken and\n"
        "converted as they arrive, on the thread Cyclone DDS delivers them on (as its ddsperf\n"
        "takes them; an image's pixels are not copied at all where the sample is XCDR1\n"
        "little-endian with unpadded rows, as Kestrel and ROS 2 write them: the image views\n"
        "them in the sample, which it keeps until the last view goes; others are deserialised\n"
        "into the block of the image the inbox's slot held before), and wait for the node's\n"
        "tick: the newest queue of them (1 under policy latest), older ones dropped. Each\n"
        "tick waits up to wait_s for a sample and emits nothing if none comes. While samples\n"
        "come less than half of coalesce_us apart, the node's thread is woken for several at\n"
        "once (a quarter of the queue, at most 16, or what came within coalesce_us after it\n"
        "began to wait, its own timer waking it then): a sample then waits up to that much\n"
        "longer, and the thread sleeps and wakes once a batch rather than once a sample; 0\n"
        "wakes it for each. Before the first publisher matches it waits without end; when the\n"
        "last one goes (ends, or its liveliness lapses) on_lost `end` ends the stream once\n"
        "what came is taken, `wait` waits for another, and each such gap is counted.\n"
        "idle_end_s ends the stream that long after the last sample.\n"
        "A sample that cannot be used (an image whose data is shorter or longer than height x\n"
        "step, over max_bytes, or of an encoding Kestrel has not) is dropped, counted and\n"
        "logged; a writer of another type on the topic is counted as inconsistent.\n"
        "Metrics: samples, bytes, rate_hz (from the first sample to the last), bad, lost\n"
        "(sequence numbers that never came, and samples the middleware reports lost), dropped\n"
        "(taken, then replaced by newer ones before a tick emitted them; after the first one\n"
        "emitted, a Kestrel publisher's also count in lost), receive_thread_s (seconds spent\n"
        "taking and converting, almost all on Cyclone DDS's threads, outside the node's CPU\n"
        "time: its receive thread, or a publisher's node thread in the same process), wakes\n"
        "(the times the node's thread slept waiting for samples), first_seq (the first\n"
        "sample's number: what a Kestrel publisher wrote before this reader had matched it\n"
        "never comes, as DDS's volatile durability has it), publishers, gaps, gap_s (the\n"
        "longest), deadline_missed, inconsistent, incompatible_qos.\n"
        "  {\"id\": \"mask\", \"type\": \"dds_subscribe\",\n"
        "   \"params\": {\"topic\": \"drone/mask\", \"message\": \"sensor_msgs/msg/Image\"}}");
    s.output<kestrel::Image>("image").doc("sensor_msgs/msg/Image");
    s.output<kestrel::VelocitySetpoint>("velocity").doc("Twist or TwistStamped");
    s.output<kestrel::Detections>("detections").doc("vision_msgs/msg/Detection2DArray");
    dds::describe_link(s);
    s.param<double>("wait_s", 0.5, "longest wait for a sample in one tick").range(0, 60);
    s.param<std::string>("on_lost", "end", "when the last publisher goes: end or wait")
        .choices({"end", "wait"});
    s.param<double>("coalesce_us", 100.0,
                    "while samples come faster than every coalesce_us / 2, one wake of the "
                    "node's thread serves several; "
                    "the longest a sample waits for others to share it, µs; 0: a wake each")
        .range(0, 1e6);
    s.param<double>("idle_end_s", 0.0,
                    "end the stream this long after the last sample; 0: never")
        .range(0, 86400);
    s.param<int>("count", 0, "samples to emit before the stream ends; 0: no limit")
        .range(0, 1 << 30);
    s.param<double>("max_bytes", 64.0 * 1024 * 1024, "largest image data taken, bytes")
        .range(1, 1e10);
    s.param<int>("frame_width", 0, "frame size given to received detections").range(0, 1 << 16);
    s.param<int>("frame_height", 0, "frame size given to received detections").range(0, 1 << 16);
  }
  void configure(const kestrel::Params& p) override {
    link_ = dds::read_link(p);
    wait_ns_ = static_cast<std::int64_t>(p.get<double>("wait_s") * 1e9);
    end_on_lost_ = p.get<std::string>("on_lost") == "end";
    idle_end_ns_ = static_cast<std::int64_t>(p.get<double>("idle_end_s") * 1e9);
    coalesce_ns_ = static_cast<std::int64_t>(p.get<double>("coalesce_us") * 1e3);
    count_ = p.get<int>("count");
    max_bytes_ = static_cast<std::size_t>(p.get<double>("max_bytes"));
    frame_size_ = {p.get<int>("frame_width"), p.get<int>("frame_height")};
  }
  void start() override {
    topic_.emplace(link_);
    domain_ = topic_->shared_domain();
    received_ns_.store(0, std::memory_order_relaxed);
    status_changed_.store(true, std::memory_order_relaxed);
    inbox_ = std::make_unique<dds::Inbox<Received>>(link_.qos.reliable ? link_.qos.queue : 1,
                                                    kMaxBatch,
                                                    std::chrono::nanoseconds(coalesce_ns_));
    // Samples are taken on the thread that delivers them, as ddsperf takes them: a wait on
    // a waitset from the node's thread cost tens of µs a 25 kB sample more on the 2-core
    // development VM (likely the wake, then a take that reads the sample from the other
    // core's cache; not measured apart).
    dds_listener_t* listener = dds_create_listener(this);
    dds_lset_data_available(listener, &DdsSubscribe::on_data_available);
    dds_lset_subscription_matched(listener, &DdsSubscribe::on_subscription_matched);
    dds_lset_liveliness_changed(listener, &DdsSubscribe::on_liveliness_changed);
    try {
      reader_ = topic_->endpoint(link_.qos, dds::End::kReader, listener);
    } catch (...) {
      dds_delete_listener(listener);
      throw;
    }
    dds_delete_listener(listener);
    dds_set_status_mask(topic_->entity(), DDS_INCONSISTENT_TOPIC_STATUS);
    last_sample_ns_ = 0;
  }
  void process(kestrel::Context& ctx) override {
    if (reader_ == 0) return ctx.end_of_stream();  // closed when its stream ended
    const std::int64_t deadline = kestrel::now_ns() + wait_ns_;
    for (;;) {
      if (take(ctx)) break;
      // Publishers matter only while there is nothing to take, and only once a status
      // listener said they changed: two status reads a sample less at a high rate.
      if (status_changed_.exchange(false, std::memory_order_acq_rel)) poll_status();
      if (lost_ && end_on_lost_ && ever_matched_) {
        // One that came between the take and the status: in the inbox, or still in the
        // reader's history with its listener call waiting behind the status's (Cyclone DDS
        // calls a reader's listeners one at a time), so take what the history holds here.
        // A listener call that took the last ones just before and converts them still ends
        // first (receive() is one call at a time), so none is lost uncounted and they reach
        // the inbox in order.
        receive(reader_);
        if (take(ctx)) break;
        ctx.log().info("the last publisher of '" + link_.topic + "' is gone: the stream ends");
        ctx.end_of_stream();
        break;
      }
      const std::int64_t now = kestrel::now_ns();
      if (idle_end_ns_ > 0 && last_sample_ns_ > 0 && now - last_sample_ns_ >= idle_end_ns_) {
        ctx.log().info("no sample on '" + link_.topic + "' for " +
                       std::to_string(idle_end_ns_ / 1'000'000) + " ms: the stream ends");
        ctx.end_of_stream();
        break;
      }
      const std::int64_t left = deadline - now;
      if (left <= 0) break;
      inbox_->wait_until(std::chrono::steady_clock::now() + std::chrono::nanoseconds(left));
    }
    // The metrics are totals: every 50 ms at most, and when the stream ends.
    const std::int64_t now = kestrel::now_ns();
    if (ctx.end_of_stream_requested() || now - published_ns_ >= dds::kMetricsPeriodNs) {
      publish(ctx);
      published_ns_ = now;
    }
    // Its stream over, the reader goes at once: left in place until the graph ends, it would
    // take and convert samples that nobody emits.
    if (ctx.end_of_stream_requested()) close();
  }
  void stop() override {
    if (reader_ > 0) publish(context());
    close();
  }
  ~DdsSubscribe() override { close(); }  // no listener may call into a node that is gone

 private:
  // One sample as the listener converted it, waiting in the inbox for the node's tick.
  struct Received {
    kestrel::PacketHeader header;
    bool numbered = false;  // its header carried a Kestrel sequence number
    std::size_t bytes = 0;  // on the wire
    std::string why;        // not empty: the sample is unusable, and why
    kestrel::Image image;
    kestrel::VelocitySetpoint velocity;
    kestrel::Detections detections;
  };

  // Cyclone DDS's listeners: on its receive thread (or, for a writer in this process, on the
  // writer's). They touch only the inbox, the atomics, receive_mutex_ and what configure() set
  // before the reader existed, so the node's thread may call receive() too.
  static void on_data_available(dds_entity_t reader, void* self) {
    static_cast<DdsSubscribe*>(self)->receive(reader);
  }
  static void on_subscription_matched(dds_entity_t, const dds_subscription_matched_status_t,
                                      void* self) {
    static_cast<DdsSubscribe*>(self)->status_changed_.store(true, std::memory_order_release);
    static_cast<DdsSubscribe*>(self)->inbox_->poke();
  }
  static void on_liveliness_changed(dds_entity_t, const dds_liveliness_changed_status_t,
                                    void* self) {
    static_cast<DdsSubscribe*>(self)->status_changed_.store(true, std::memory_order_release);
    static_cast<DdsSubscribe*>(self)->inbox_->poke();
  }
  void receive(dds_entity_t reader) {
    // Uncontended but at the stream's end, when the node's thread takes what is left.
    std::lock_guard lock(receive_mutex_);
    const std::int64_t began = kestrel::now_ns();
    // The serialized samples, converted here: an image's pixels left in the sample, which
    // the image then holds (or, for a layout not read in place, deserialised straight into the
    // slot's block), rather than into a loan and then from the loan into the slot. Up to
    // kTakeAtOnce a take, as ddsperf's listener takes them: a take that comes back short has
    // emptied the history, so the second take that would find it empty (an entity pin and the
    // reader's locks) is spared. Cyclone DDS calls this again for a sample stored after it.
    ddsi_serdata* sd[kTakeAtOnce];
    dds_sample_info_t info[kTakeAtOnce];
    for (;;) {
      const dds_return_t n = dds_takecdr(reader, sd, kTakeAtOnce, info, DDS_ANY_STATE);
      for (dds_return_t i = 0; i < n; ++i) {
        Received* r = nullptr;
        if (info[i].valid_data) {
          r = inbox_->begin();
          convert(*sd[i], *r);
        }
        // The take's reference, given back before the node's thread is woken for it, not
        // while that thread starts (a viewed image keeps one of its own).
        ddsi_serdata_unref(sd[i]);
        if (r) inbox_->commit(r);
      }
      if (n < static_cast<dds_return_t>(kTakeAtOnce)) break;
    }
    received_ns_.fetch_add(kestrel::now_ns() - began, std::memory_order_relaxed);
  }
  void convert(const ddsi_serdata& sd, Received& r) const {
    r.header = {0, kestrel::now_ns()};
    r.numbered = false;
    r.why.clear();
    switch (link_.message) {
      case dds::Message::kImage: {
        // No copy where the sample's layout allows (as Kestrel and ROS 2 write them): the
        // image views the pixels in the sample, which it keeps until the last view goes.
        dds::ImageView v;
        v.header = r.header;
        if (dds::view_serdata(sd, max_bytes_, r.image, v, domain_)) {
          r.why = std::move(v.why);
          r.header = v.header;
          r.numbered = v.numbered;
          r.bytes = v.bytes;
          break;
        }
        dds::Received<sensor_msgs_msg_dds__Image_> s;
        r.why = dds::from_serdata(sd, max_bytes_, s, r.image);
        r.numbered = dds::read_header(s.msg.header, r.header);
        r.bytes = dds::wire_size(s.msg);
        break;
      }
      case dds::Message::kTwist: {
        dds::Received<geometry_msgs_msg_dds__Twist_> s;
        if (!s.from(sd)) r.why = dds::kNotDeserialised;
        r.velocity = dds::from_ros(s.msg);
        r.bytes = dds::wire_size(s.msg);
        break;
      }
      case dds::Message::kTwistStamped: {
        dds::Received<geometry_msgs_msg_dds__TwistStamped_> s;
        if (!s.from(sd)) r.why = dds::kNotDeserialised;
        r.numbered = dds::read_header(s.msg.header, r.header);
        r.velocity = dds::from_ros(s.msg.twist);
        r.bytes = dds::wire_size(s.msg);
        break;
      }
      case dds::Message::kDetections: {
        dds::Received<vision_msgs_msg_dds__Detection2DArray_> s;
        if (!s.from(sd)) r.why = dds::kNotDeserialised;
        r.numbered = dds::read_header(s.msg.header, r.header);
        dds::from_ros(s.msg, r.detections);
        r.detections.heat_map.release();  // none travels
        r.bytes = dds::wire_size(s.msg);
        break;
      }
    }
  }

  // The oldest sample the listener has converted, emitted; false when none is left to emit.
  bool take(kestrel::Context& ctx) {
    while (inbox_->take(got_)) {
      if (lost_) poll_status();  // a sample after a gap: its publisher has come
      if (emit(ctx, got_)) return true;
    }
    return false;
  }
  bool emit(kestrel::Context& ctx, Received& r) {
    bytes_ += r.bytes;
    if (!r.why.empty()) {
      if (bad_++ % 100 == 0) {
        ctx.log().warn("dropped a sample from '" + link_.topic + "': " + r.why + " (" +
                       std::to_string(bad_) + " so far)");
      }
      return false;
    }
    kestrel::PacketHeader h = r.header;
    if (r.numbered) {
      // Sequence numbers that never came: skipped by the publisher's far end or lost on the
      // way. A number that goes back is a publisher that started again.
      if (have_seq_ && h.seq > last_seq_ + 1) lost_seq_ += h.seq - last_seq_ - 1;
      if (!have_seq_) first_seq_ = static_cast<std::int64_t>(h.seq);
      have_seq_ = true;
      last_seq_ = h.seq;
    } else {
      h.seq = next_seq_;
    }
    next_seq_ = h.seq + 1;
    ctx.set_seq(h.seq);
    ctx.set_capture_ns(h.capture_ns);
    // The received buffers go out in pooled objects; the pool's old ones go back to the
    // inbox's slot for the next sample.
    using std::swap;
    switch (link_.message) {
      case dds::Message::kImage: {
        auto img = ctx.reuse<kestrel::Image>("image");
        swap(*img, r.image);
        ctx.emit("image", std::move(img));
        break;
      }
      case dds::Message::kTwist:
      case dds::Message::kTwistStamped:
        ctx.emit("velocity", r.velocity);
        break;
      case dds::Message::kDetections: {
        auto dets = ctx.reuse<kestrel::Detections>("detections");
        swap(*dets, r.detections);
        dets->frame_size = frame_size_;
        ctx.emit("detections", std::move(dets));
        break;
      }
    }
    ++samples_;
    last_sample_ns_ = kestrel::now_ns();
    if (samples_ == 1) first_sample_ns_ = last_sample_ns_;
    if (count_ > 0 && samples_ >= static_cast<std::uint64_t>(count_)) ctx.end_of_stream();
    return true;
  }
  void close() {
    // Deleting the reader waits for a listener call in progress; none comes after it.
    if (reader_ > 0) dds_delete(reader_);
    reader_ = 0;
    topic_.reset();
  }
  // Publishers come and go: matched and alive writers, and the gaps without one.
  void poll_status() {
    dds_subscription_matched_status_t m{};
    dds_get_subscription_matched_status(reader_, &m);
    dds_liveliness_changed_status_t l{};
    dds_get_liveliness_changed_status(reader_, &l);
    // Matched and alive: a writer whose liveliness lapsed (its process hung or died without
    // a word) counts as gone, though it stays matched until its participant's lease ends.
    publishers_ = (l.alive_count == 0 && l.not_alive_count > 0) ? 0 : m.current_count;
    // A publisher that came and went between two ticks was matched all the same.
    if (m.total_count > 0 && publishers_ == 0 && !ever_matched_) {
      ever_matched_ = true;
      lost_ = false;
    }
    const std::int64_t now = kestrel::now_ns();
    if (publishers_ > 0) {
      if (lost_ && ever_matched_) {
        const double gap = (now - lost_at_ns_) * 1e-9;
        gap_s_ = std::max(gap_s_, gap);
        context().log().info("a publisher of '" + link_.topic + "' is back after " +
                             std::to_string(gap) + " s");
      }
      ever_matched_ = true;
      lost_ = false;
    } else if (ever_matched_ && !lost_) {
      lost_ = true;
      lost_at_ns_ = now;
      ++gaps_;
      context().log().info("no publisher of '" + link_.topic + "' is left");
    }
  }
  void publish(kestrel::Context& ctx) {
    poll_status();
    dds_sample_lost_status_t sl{};
    dds_get_sample_lost_status(reader_, &sl);
    dds_requested_deadline_missed_status_t dm{};
    dds_get_requested_deadline_missed_status(reader_, &dm);
    dds_inconsistent_topic_status_t it{};
    dds_get_inconsistent_topic_status(topic_->entity(), &it);
    dds_requested_incompatible_qos_status_t iq{};
    dds_get_requested_incompatible_qos_status(reader_, &iq);
    // A writer of another type on the topic: Cyclone DDS reports it as the topic's
    // inconsistency or, with type information, as an incompatible type-consistency QoS.
    const std::uint32_t typed = it.total_count - topic_inconsistent_;
    topic_inconsistent_ = it.total_count;
    std::uint32_t incompatible = iq.total_count - reader_incompatible_;
    reader_incompatible_ = iq.total_count;
    std::uint32_t other_type = typed;
    if (incompatible > 0 && iq.last_policy_id == DDS_TYPE_CONSISTENCY_ENFORCEMENT_QOS_POLICY_ID) {
      other_type += incompatible;
      incompatible = 0;
    }
    if (other_type > 0) {
      ctx.log().warn("'" + link_.topic + "': a writer of another type than " +
                     dds::message_names()[static_cast<std::size_t>(link_.message)] +
                     " is on the topic; its samples are not taken");
    }
    if (incompatible > 0) {
      ctx.log().warn("'" + link_.topic + "': a writer with incompatible QoS (policy id " +
                     std::to_string(iq.last_policy_id) +
                     ": reliability, deadline or liveliness) is not matched");
    }
    inconsistent_ += other_type;
    incompatible_ += incompatible;
    ctx.metric("samples", samples_);
    ctx.metric("bytes", bytes_);
    ctx.metric("rate_hz", samples_ > 1 ? (samples_ - 1) * 1e9 / double(last_sample_ns_ -
                                                                       first_sample_ns_)
                                       : 0.0);
    ctx.metric("bad", bad_);
    ctx.metric("lost", lost_seq_ + sl.total_count);
    ctx.metric("dropped", inbox_ ? inbox_->dropped() : 0);
    ctx.metric("wakes", inbox_ ? inbox_->sleeps() : 0);
    ctx.metric("receive_thread_s", received_ns_.load(std::memory_order_relaxed) * 1e-9);
    ctx.metric("first_seq", first_seq_);
    ctx.metric("publishers", publishers_);
    ctx.metric("gaps", gaps_);
    ctx.metric("gap_s", gap_s_);
    ctx.metric("deadline_missed", dm.total_count);
    ctx.metric("inconsistent", inconsistent_);
    ctx.metric("incompatible_qos", incompatible_);
  }

  // The most samples one wake of the node's thread waits for.
  static constexpr std::size_t kMaxBatch = 16;
  // The most samples one take asks for.
  static constexpr std::uint32_t kTakeAtOnce = 16;

  dds::Link link_;
  std::int64_t published_ns_ = 0, coalesce_ns_ = 0;
  std::int64_t wait_ns_ = 0, idle_end_ns_ = 0, last_sample_ns_ = 0, lost_at_ns_ = 0;
  std::int64_t first_sample_ns_ = 0;
  std::int64_t first_seq_ = -1;  // of the first numbered sample taken; -1: none yet
  bool end_on_lost_ = true, ever_matched_ = false, lost_ = false, have_seq_ = false;
  int count_ = 0;
  std::size_t max_bytes_ = 0;
  cv::Size frame_size_;
  std::optional<dds::Topic> topic_;
  // The topic's participant, for the images that view received samples to keep (the listener
  // reads it; set in start(), before the reader exists).
  std::shared_ptr<const dds::Participant> domain_;
  dds_entity_t reader_ = 0;
  std::unique_ptr<dds::Inbox<Received>> inbox_;  // from the listener to the node's thread
  Received got_;  // the sample being emitted; its old buffers go back to the inbox
  std::atomic<std::int64_t> received_ns_{0};  // time in receive(), on Cyclone DDS's threads
  std::mutex receive_mutex_;  // one receive() at a time: the listener's, or the node's
  std::atomic<bool> status_changed_{true};  // a matched or liveliness listener ran
  std::uint64_t next_seq_ = 0, last_seq_ = 0;
  std::uint64_t samples_ = 0, bytes_ = 0, bad_ = 0, lost_seq_ = 0, gaps_ = 0;
  std::uint32_t publishers_ = 0, inconsistent_ = 0, incompatible_ = 0;
  std::uint32_t topic_inconsistent_ = 0, reader_incompatible_ = 0;  // the statuses' totals
  double gap_s_ = 0;
};

}  // namespace

KESTREL_NODE(DdsSubscribe, "dds_subscribe");
