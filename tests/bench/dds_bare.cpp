// Cyclone DDS alone, with Kestrel's message: sensor_msgs/msg/Image on rt/<topic>, XCDR1, the
// QoS of the DDS nodes' policy block (reliable; the writer keep-all with a queue of samples, the
// reader keep-last queue), written and taken the way ddsperf does it: a batching writer flushed
// after each write, and a reader that takes in its listener on Cyclone DDS's receive thread. For
// tests/bench/dds.sh: ddsperf's own type (a key, a sequence number, a sequence of octets) is not
// Kestrel's, and this tool tells, with Kestrel's type and QoS, what Kestrel's publisher and
// subscriber add to the middleware's own cost, and which of the two adds it.
//
//   dds_bare pub DOMAIN TOPIC WIDTH HEIGHT CHANNELS COUNT RATE_HZ QUEUE
//     waits up to 30 s for a reader, then writes COUNT mono8/bgr8 images at RATE_HZ (absolute
//     deadlines on the steady clock), header.stamp the wall clock just before each write and
//     header.frame_id "bare#<n>", so a Kestrel subscriber numbers and times them; then waits
//     up to 5 s for the acknowledgements.
//   dds_bare sub DOMAIN TOPIC COUNT QUEUE
//     takes COUNT samples (or ends 5 s after the last, or 30 s without a first) and prints
//     "samples N p50_us X p99_us Y": header.stamp to the listener's take, on the wall clock
//     (one clock on one machine).
//
// Linked against Cyclone DDS and the generated types only: not libkestrel, whose allocator
// hooks and heap thresholds would no longer make it the middleware alone.
#include <dds/dds.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <mutex>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "ros2_msgs.h"

namespace {

using Clock = std::chrono::steady_clock;
constexpr long kMaxCount = 10'000'000;  // the subscriber keeps a latency for each

std::int64_t wall_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(
             std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// A whole non-negative number from argv, or an exit naming the argument.
long number(const char* text, const char* what, long lo, long hi) {
  char* end = nullptr;
  const long v = std::strtol(text, &end, 10);
  if (end == text || *end != '\0' || v < lo || v > hi) {
    std::fprintf(stderr, "dds_bare: %s must be a whole number in [%ld, %ld], not '%s'\n", what, lo,
                 hi, text);
    std::exit(2);
  }
  return v;
}

void check(dds_return_t rc, const char* what) {
  if (rc < 0) {
    std::fprintf(stderr, "dds_bare: %s failed: %s\n", what, dds_strretcode(rc));
    std::exit(1);
  }
}

dds_qos_t* link_qos(int queue, bool writer) {
  dds_qos_t* q = dds_create_qos();
  dds_qset_reliability(q, DDS_RELIABILITY_RELIABLE, DDS_SECS(10));
  dds_qset_durability(q, DDS_DURABILITY_VOLATILE);
  if (writer) {
    dds_qset_history(q, DDS_HISTORY_KEEP_ALL, 0);
    dds_qset_resource_limits(q, queue, DDS_LENGTH_UNLIMITED, DDS_LENGTH_UNLIMITED);
  } else {
    dds_qset_history(q, DDS_HISTORY_KEEP_LAST, queue);
  }
  return q;
}

// A participant on `domain` and the image topic on it, or an exit naming the call that failed.
std::pair<dds_entity_t, dds_entity_t> open_topic(int domain, const std::string& topic) {
  const dds_entity_t dp = dds_create_participant(domain, nullptr, nullptr);
  check(dp, "dds_create_participant");
  const dds_entity_t tp =
      dds_create_topic(dp, &sensor_msgs_msg_dds__Image__desc, topic.c_str(), nullptr, nullptr);
  check(tp, "dds_create_topic");
  return {dp, tp};
}

int publish(int domain, const std::string& topic, int width, int height, int channels, long count,
            long rate_hz, int queue) {
  const auto [dp, tp] = open_topic(domain, topic);
  dds_qos_t* q = link_qos(queue, true);
  dds_write_set_batch(true);  // as ddsperf: written into a message, sent by the flush
  const dds_entity_t wr = dds_create_writer(dp, tp, q, nullptr);
  dds_delete_qos(q);
  check(wr, "dds_create_writer");
  const auto give_up = Clock::now() + std::chrono::seconds(30);
  for (;;) {
    dds_publication_matched_status_t st{};
    check(dds_get_publication_matched_status(wr, &st), "dds_get_publication_matched_status");
    if (st.current_count > 0) break;
    if (Clock::now() > give_up) {
      std::fprintf(stderr, "dds_bare: no reader on '%s' within 30 s\n", topic.c_str());
      dds_delete(dp);
      return 1;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  std::vector<std::uint8_t> pixels(static_cast<std::size_t>(width) * height * channels, 0x80);
  char encoding[8];
  std::snprintf(encoding, sizeof encoding, "%s", channels == 3 ? "bgr8" : "mono8");
  char frame_id[32];
  sensor_msgs_msg_dds__Image_ m{};
  m.height = static_cast<std::uint32_t>(height);
  m.width = static_cast<std::uint32_t>(width);
  m.encoding = encoding;
  m.step = static_cast<std::uint32_t>(width * channels);
  m.data._buffer = pixels.data();
  m.data._length = m.data._maximum = static_cast<std::uint32_t>(pixels.size());
  const auto period = std::chrono::nanoseconds(1'000'000'000 / rate_hz);
  auto due = Clock::now();
  for (long i = 0; i < count; ++i) {
    due += period;
    std::this_thread::sleep_until(due);
    const std::int64_t stamp = wall_ns();
    m.header.stamp.sec = static_cast<std::int32_t>(stamp / 1'000'000'000);
    m.header.stamp.nanosec = static_cast<std::uint32_t>(stamp % 1'000'000'000);
    std::snprintf(frame_id, sizeof frame_id, "bare#%ld", i);
    m.header.frame_id = frame_id;
    check(dds_write(wr, &m), "dds_write");
    dds_write_flush(wr);
  }
  const dds_return_t acked = dds_wait_for_acks(wr, DDS_SECS(5));
  dds_delete(dp);
  if (acked != DDS_RETCODE_OK) {
    std::fprintf(stderr, "dds_bare: not every sample was acknowledged within 5 s: %s\n",
                 dds_strretcode(acked));
    return 1;
  }
  return 0;
}

// What the listener saw, read by the main thread once the reader is gone.
struct Taken {
  std::mutex mutex;
  std::vector<std::int64_t> latency_ns;
  std::atomic<long> count{0};
  std::atomic<std::int64_t> last_ns{0};  // steady clock, of the last take
  sensor_msgs_msg_dds__Image_ sample{};  // taken into, as ddsperf takes into its own
};

void on_data_available(dds_entity_t reader, void* arg) {
  auto& t = *static_cast<Taken*>(arg);
  void* samples[1] = {&t.sample};
  dds_sample_info_t info[1];
  while (dds_take(reader, samples, info, 1, 1) > 0) {
    const std::int64_t now = wall_ns();
    if (!info[0].valid_data) continue;
    const std::int64_t stamp =
        std::int64_t{t.sample.header.stamp.sec} * 1'000'000'000 + t.sample.header.stamp.nanosec;
    {
      std::lock_guard lock(t.mutex);
      t.latency_ns.push_back(now - stamp);
    }
    t.last_ns.store(Clock::now().time_since_epoch().count(), std::memory_order_relaxed);
    t.count.fetch_add(1, std::memory_order_release);
  }
}

int subscribe(int domain, const std::string& topic, long count, int queue) {
  Taken taken;
  taken.latency_ns.reserve(static_cast<std::size_t>(count));
  const auto [dp, tp] = open_topic(domain, topic);
  dds_qos_t* q = link_qos(queue, false);
  dds_listener_t* l = dds_create_listener(&taken);
  dds_lset_data_available(l, &on_data_available);
  const dds_entity_t rd = dds_create_reader(dp, tp, q, l);
  dds_delete_listener(l);
  dds_delete_qos(q);
  check(rd, "dds_create_reader");
  const auto began = Clock::now();
  for (;;) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
    const long n = taken.count.load(std::memory_order_acquire);
    if (n >= count) break;
    const auto now = Clock::now();
    const auto last =
        Clock::time_point(Clock::duration(taken.last_ns.load(std::memory_order_relaxed)));
    if (n == 0 ? now - began > std::chrono::seconds(30) : now - last > std::chrono::seconds(5)) {
      break;
    }
  }
  dds_delete(dp);  // no listener call runs after this returns
  dds_sample_free(&taken.sample, &sensor_msgs_msg_dds__Image__desc, DDS_FREE_CONTENTS);
  std::vector<std::int64_t>& v = taken.latency_ns;
  if (v.empty()) {
    std::fprintf(stderr, "dds_bare: no sample on '%s'\n", topic.c_str());
    return 1;
  }
  std::sort(v.begin(), v.end());
  // The rank Kestrel's histograms take, floor(p (n - 1)), so that both count alike.
  const auto at = [&](double p) {
    return v[static_cast<std::size_t>(p * static_cast<double>(v.size() - 1))];
  };
  std::printf("samples %zu p50_us %.1f p99_us %.1f\n", v.size(), at(0.5) / 1e3, at(0.99) / 1e3);
  return 0;
}

void usage() {
  std::fprintf(stderr,
               "usage: dds_bare pub DOMAIN TOPIC WIDTH HEIGHT CHANNELS COUNT RATE_HZ QUEUE\n"
               "       dds_bare sub DOMAIN TOPIC COUNT QUEUE\n");
  std::exit(2);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 2) usage();
  const std::string mode = argv[1];
  if (mode == "pub" && argc == 10) {
    const long channels = number(argv[6], "CHANNELS", 1, 3);
    if (channels == 2) {
      std::fprintf(stderr, "dds_bare: CHANNELS must be 1 (mono8) or 3 (bgr8), not 2\n");
      return 2;
    }
    return publish(static_cast<int>(number(argv[2], "DOMAIN", 0, 232)), argv[3],
                   static_cast<int>(number(argv[4], "WIDTH", 1, 1 << 14)),
                   static_cast<int>(number(argv[5], "HEIGHT", 1, 1 << 14)),
                   static_cast<int>(channels), number(argv[7], "COUNT", 1, kMaxCount),
                   number(argv[8], "RATE_HZ", 1, 100000),
                   static_cast<int>(number(argv[9], "QUEUE", 1, 1 << 20)));
  }
  if (mode == "sub" && argc == 6) {
    return subscribe(static_cast<int>(number(argv[2], "DOMAIN", 0, 232)), argv[3],
                     number(argv[4], "COUNT", 1, kMaxCount),
                     static_cast<int>(number(argv[5], "QUEUE", 1, 1 << 20)));
  }
  usage();
}
