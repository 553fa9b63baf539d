// The DDS nodes: the ROS 2 messages both ways, the header that carries a packet's sequence
// number and capture time, bad samples, publishers that come and go.
#include <gtest/gtest.h>

#include <chrono>
#include <kestrel/clock.hpp>
#include <kestrel/dds/dds.hpp>
#include <kestrel/error.hpp>
#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>
#include <nlohmann/json.hpp>
#include <optional>
#include <tuple>

namespace {

namespace dds = kestrel::dds;
using json = nlohmann::json;
using kestrel::testing::Harness;

// Every test has a domain of its own: ctest runs tests side by side on this machine. Domains
// 60-100: their ports (7400 + 250 d + 10 + 2 x participant) stay below Linux's ephemeral
// range (32768-60999), where another program's socket could take a participant's port.
json link_params(int domain, const std::string& topic, const std::string& message,
                 json more = json::object()) {
  json p = {{"domain", domain}, {"topic", topic}, {"message", message}};
  p.update(more);
  return p;
}

json with(json p, const json& more) {
  p.update(more);
  return p;
}

// Ticks `h` until output `port` holds `want` packets, the stream ends or 20 s pass.
std::size_t tick_until(Harness& h, const std::string& port, std::size_t want) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  while (h.packets(port).size() < want && !h.ended() &&
         std::chrono::steady_clock::now() < deadline)
    h.process();
  return h.packets(port).size();
}

cv::Mat pattern(int rows, int cols, int type) {
  cv::Mat m(rows, cols, type);
  cv::randu(m, cv::Scalar::all(0), cv::Scalar::all(255));
  return m;
}

TEST(DdsNames, TopicsAndTypesAreRos2s) {
  EXPECT_EQ(dds::topic_name("drone/mask"), "rt/drone/mask");
  EXPECT_EQ(dds::topic_name("/cmd_vel"), "rt/cmd_vel");
  for (const char* bad : {"", "/", "a b", "a//b", "a/", "mask-1"})
    EXPECT_THROW(dds::topic_name(bad), kestrel::Error) << bad;
  EXPECT_STREQ(dds::descriptor(dds::Message::kImage)->m_typename,
               "sensor_msgs::msg::dds_::Image_");
  EXPECT_STREQ(dds::descriptor(dds::Message::kTwist)->m_typename,
               "geometry_msgs::msg::dds_::Twist_");
  EXPECT_STREQ(dds::descriptor(dds::Message::kTwistStamped)->m_typename,
               "geometry_msgs::msg::dds_::TwistStamped_");
  EXPECT_STREQ(dds::descriptor(dds::Message::kDetections)->m_typename,
               "vision_msgs::msg::dds_::Detection2DArray_");
  try {
    dds::message_of("sensor_msgs/msg/CompressedImage");
    FAIL();
  } catch (const kestrel::Error& e) {
    EXPECT_NE(std::string(e.what()).find("known: sensor_msgs/msg/Image"), std::string::npos);
  }
}

TEST(DdsHeader, CarriesTheSequenceNumberAndTheCaptureTime) {
  const kestrel::PacketHeader sent{4711, kestrel::now_ns() - 3'000'000};
  std::string storage;
  std_msgs_msg_dds__Header_ h{};
  dds::write_header(sent, "bottom_camera", storage, h);
  EXPECT_STREQ(h.frame_id, "bottom_camera#4711");
  EXPECT_EQ(dds::frame_of(h.frame_id), "bottom_camera");
  // A wall-clock stamp: within a minute of now since 1970.
  const auto wall_s = std::chrono::duration_cast<std::chrono::seconds>(
                          std::chrono::system_clock::now().time_since_epoch())
                          .count();
  EXPECT_NEAR(h.stamp.sec, wall_s, 60);
  EXPECT_LT(h.stamp.nanosec, 1'000'000'000u);
  kestrel::PacketHeader got{0, 0};
  ASSERT_TRUE(dds::read_header(h, got));
  EXPECT_EQ(got.seq, 4711u);
  EXPECT_NEAR(static_cast<double>(got.capture_ns - sent.capture_ns), 0.0, 1e6);  // 1 ms
  // A ROS 2 peer's frame_id carries no number: the header says so and keeps the seq.
  char plain[] = "base_link";
  h.frame_id = plain;
  got.seq = 9;
  EXPECT_FALSE(dds::read_header(h, got));
  EXPECT_EQ(got.seq, 9u);
  char odd[] = "cam#12x";
  h.frame_id = odd;
  EXPECT_FALSE(dds::read_header(h, got));
}

TEST(DdsImage, GoesOutWithoutACopyAndComesBackEqual) {
  cv::Mat big = pattern(6, 8, CV_8UC3);
  kestrel::Image in{big(cv::Rect(1, 1, 3, 2)), "bgr8"};  // not continuous
  sensor_msgs_msg_dds__Image_ m{};
  cv::Mat scratch;
  dds::to_ros(in, m, scratch);
  EXPECT_EQ(m.height, 2u);
  EXPECT_EQ(m.width, 3u);
  EXPECT_EQ(m.step, 9u);
  EXPECT_STREQ(m.encoding, "bgr8");
  EXPECT_EQ(m.is_bigendian, 0);
  ASSERT_EQ(m.data._length, 18u);
  EXPECT_EQ(m.data._buffer, scratch.data);
  kestrel::Image out;
  EXPECT_EQ(dds::from_ros(m, 1 << 20, out), "");
  EXPECT_EQ(out.encoding, "bgr8");
  EXPECT_EQ(cv::norm(out.mat, in.mat, cv::NORM_INF), 0.0);
  // A continuous frame is sent from its own pixels.
  kestrel::Image whole{pattern(4, 5, CV_32FC1), "f32"};
  dds::to_ros(whole, m, scratch);
  EXPECT_EQ(m.data._buffer, whole.mat.data);
  EXPECT_STREQ(m.encoding, "32FC1");
  EXPECT_EQ(m.step, 20u);
  EXPECT_EQ(dds::from_ros(m, 1 << 20, out), "");
  EXPECT_EQ(out.encoding, "f32");
  EXPECT_EQ(out.mat.type(), CV_32FC1);
  EXPECT_EQ(cv::norm(out.mat, whole.mat, cv::NORM_INF), 0.0);
  EXPECT_THROW(dds::to_ros(kestrel::Image{whole.mat, "yuv"}, m, scratch), kestrel::Error);
}

TEST(DdsImage, PaddedRowsAreTakenRowByRow) {
  std::vector<std::uint8_t> data(2 * 8, 0xEE);  // 3 mono8 pixels a row, 8-byte step
  for (int y = 0; y < 2; ++y)
    for (int x = 0; x < 3; ++x) data[y * 8 + x] = static_cast<std::uint8_t>(10 * y + x);
  sensor_msgs_msg_dds__Image_ m{};
  char enc[] = "mono8";
  m.encoding = enc;
  m.height = 2;
  m.width = 3;
  m.step = 8;
  m.data._buffer = data.data();
  m.data._length = static_cast<std::uint32_t>(data.size());
  kestrel::Image out;
  ASSERT_EQ(dds::from_ros(m, 1 << 20, out), "");
  ASSERT_EQ(out.mat.size(), cv::Size(3, 2));
  EXPECT_EQ(out.mat.at<std::uint8_t>(1, 2), 12);
  EXPECT_EQ(out.mat.at<std::uint8_t>(0, 0), 0);
}

TEST(DdsImage, ABadImageSaysWhatIsWrong) {
  std::vector<std::uint8_t> data(64);
  char mono[] = "mono8", yuv[] = "yuv422", mono16[] = "mono16";
  auto image = [&](std::uint32_t w, std::uint32_t h, std::uint32_t step, std::uint32_t len) {
    sensor_msgs_msg_dds__Image_ m{};
    m.encoding = mono;
    m.width = w;
    m.height = h;
    m.step = step;
    m.data._buffer = data.data();
    m.data._length = len;
    return m;
  };
  kestrel::Image out;
  auto m = image(4, 4, 4, 15);
  EXPECT_EQ(dds::from_ros(m, 1 << 20, out), "truncated: data holds 15 bytes, height x step needs 16");
  m = image(4, 4, 4, 17);
  EXPECT_EQ(dds::from_ros(m, 1 << 20, out), "oversized: data holds 17 bytes, height x step needs 16");
  m = image(4, 4, 3, 12);
  EXPECT_EQ(dds::from_ros(m, 1 << 20, out), "step 3 is shorter than a row of 4 pixels (4 bytes)");
  m = image(4, 4, 4, 16);
  EXPECT_EQ(dds::from_ros(m, 10, out), "height x step is 16 bytes, over max_bytes 10");
  m = image(0, 4, 4, 0);
  EXPECT_EQ(dds::from_ros(m, 1 << 20, out), "the image is empty (0x4)");
  m = image(4, 4, 4, 16);
  m.encoding = yuv;
  EXPECT_EQ(dds::from_ros(m, 1 << 20, out), "encoding 'yuv422' is not one Kestrel has");
  m = image(4, 4, 8, 32);
  m.encoding = mono16;
  m.is_bigendian = 1;
  EXPECT_EQ(dds::from_ros(m, 1 << 20, out), "big-endian pixels are not taken");
}

// Images written and taken back in their serialized form, in one participant: Cyclone DDS
// delivers them locally, with no network.
class SerializedImages {
 public:
  explicit SerializedImages(int domain = 80) : participant_(dds::Participant::open(domain, "")) {
    topic_ = dds_create_topic(participant_->entity(), dds::descriptor(dds::Message::kImage),
                              "rt/test/serdata", nullptr, nullptr);
    dds::LinkQos q;
    q.queue = 16;
    dds_qos_t* wq = dds::make_qos(q, dds::End::kWriter);
    dds_qos_t* rq = dds::make_qos(q, dds::End::kReader);
    writer_ = dds_create_writer(participant_->entity(), topic_, wq, nullptr);
    reader_ = dds_create_reader(participant_->entity(), topic_, rq, nullptr);
    dds_delete_qos(wq);
    dds_delete_qos(rq);
    waitset_ = dds_create_waitset(participant_->entity());
    dds_waitset_attach(waitset_, dds_create_readcondition(reader_, DDS_ANY_STATE), 0);
  }
  ~SerializedImages() {
    dds_delete(waitset_);
    dds_delete(reader_);
    dds_delete(writer_);
    dds_delete(topic_);
  }
  // `rows` x `cols` pixels of `encoding` counting up from `first`, `extra` bytes past them,
  // rows `pad` bytes longer than their pixels.
  ddsi_serdata* write_and_take(int rows, int cols, const char* encoding, int elem,
                               std::uint8_t first, int extra = 0, int pad = 0) {
    std::vector<std::uint8_t> data(std::size_t(rows) * (cols * elem + pad) + extra);
    for (std::size_t i = 0; i < data.size(); ++i) data[i] = std::uint8_t(first + i);
    sensor_msgs_msg_dds__Image_ m{};
    char frame[] = "cam#7";
    m.header.frame_id = frame;
    m.encoding = const_cast<char*>(encoding);
    m.height = static_cast<std::uint32_t>(rows);
    m.width = static_cast<std::uint32_t>(cols);
    m.step = static_cast<std::uint32_t>(cols * elem + pad);
    m.data._buffer = data.data();
    m.data._length = m.data._maximum = static_cast<std::uint32_t>(data.size());
    if (dds_write(writer_, &m) != DDS_RETCODE_OK) return nullptr;
    dds_waitset_wait(waitset_, nullptr, 0, DDS_SECS(10));
    ddsi_serdata* sd = nullptr;
    dds_sample_info_t info;
    return dds_takecdr(reader_, &sd, 1, &info, DDS_ANY_STATE) == 1 ? sd : nullptr;
  }

 private:
  std::shared_ptr<dds::Participant> participant_;
  dds_entity_t topic_ = 0, writer_ = 0, reader_ = 0, waitset_ = 0;
};

// The pixels `write_and_take` counted up from `first`, as `rows` x `cols` of `type`.
cv::Mat counting(int rows, int cols, int type, std::uint8_t first) {
  cv::Mat m(rows, cols, type);
  for (std::size_t i = 0; i < m.total() * m.elemSize(); ++i) m.data[i] = std::uint8_t(first + i);
  return m;
}

TEST(DdsImage, ASerializedSampleLandsInTheBlockOfTheFrameBefore) {
  SerializedImages link;
  kestrel::Image out;
  bool landed = false;  // the last sample's pixels were deserialised into out's block
  // Takes a sample into `out`: why it is unusable, or "".
  auto take = [&](ddsi_serdata* sd) {
    if (!sd) return std::string("no sample came");
    dds::Received<sensor_msgs_msg_dds__Image_> r;
    std::string why = dds::from_serdata(*sd, 1 << 20, r, out);
    landed = r.borrowed_data;
    ddsi_serdata_unref(sd);
    return why;
  };
  // The first frame has no block to land in: it is copied.
  ASSERT_EQ(take(link.write_and_take(4, 5, "mono8", 1, 0)), "");
  EXPECT_FALSE(landed);
  EXPECT_EQ(cv::norm(out.mat, counting(4, 5, CV_8UC1, 0), cv::NORM_INF), 0.0);
  // The second makes the block of a row more, and lands in it; the third in the same block.
  ASSERT_EQ(take(link.write_and_take(4, 5, "mono8", 1, 10)), "");
  EXPECT_TRUE(landed);
  EXPECT_EQ(cv::norm(out.mat, counting(4, 5, CV_8UC1, 10), cv::NORM_INF), 0.0);
  const std::uint8_t* block = out.mat.datastart;
  EXPECT_EQ(out.mat.datalimit - out.mat.datastart, 25);
  ASSERT_EQ(take(link.write_and_take(4, 5, "mono8", 1, 20)), "");
  EXPECT_TRUE(landed);
  EXPECT_EQ(out.mat.datastart, block);
  EXPECT_EQ(out.mat.size(), cv::Size(5, 4));
  EXPECT_TRUE(out.mat.isContinuous());
  EXPECT_EQ(out.encoding, "mono8");
  EXPECT_EQ(cv::norm(out.mat, counting(4, 5, CV_8UC1, 20), cv::NORM_INF), 0.0);
  // A larger frame fills the block: taken again whole, not cut short at the block's end.
  ASSERT_EQ(take(link.write_and_take(8, 5, "mono8", 1, 30)), "");
  EXPECT_FALSE(landed);
  EXPECT_EQ(cv::norm(out.mat, counting(8, 5, CV_8UC1, 30), cv::NORM_INF), 0.0);
  // A smaller one of the same width and type lands in the block, fewer rows of it.
  ASSERT_EQ(take(link.write_and_take(8, 5, "mono8", 1, 40)), "");
  ASSERT_EQ(take(link.write_and_take(2, 5, "mono8", 1, 50)), "");
  EXPECT_TRUE(landed);
  EXPECT_EQ(out.mat.size(), cv::Size(5, 2));
  EXPECT_EQ(cv::norm(out.mat, counting(2, 5, CV_8UC1, 50), cv::NORM_INF), 0.0);
  // Another layout that the block holds whole is copied out of it.
  ASSERT_EQ(take(link.write_and_take(1, 2, "bgr8", 3, 60)), "");
  EXPECT_TRUE(landed);
  EXPECT_EQ(out.mat.type(), CV_8UC3);
  EXPECT_EQ(out.encoding, "bgr8");
  EXPECT_EQ(cv::norm(out.mat, counting(1, 2, CV_8UC3, 60), cv::NORM_INF), 0.0);
  // Data longer than height x step: inside the block and past its end, both said.
  ASSERT_EQ(take(link.write_and_take(1, 2, "bgr8", 3, 70)), "");
  EXPECT_TRUE(landed);
  block = out.mat.datastart;
  EXPECT_EQ(take(link.write_and_take(1, 2, "bgr8", 3, 0, 1)),
            "oversized: data holds 7 bytes, height x step needs 6");
  EXPECT_EQ(take(link.write_and_take(1, 2, "bgr8", 3, 0, 100)),
            "oversized: data holds 106 bytes, height x step needs 6");
  // The block of the last good frame is kept for the next.
  ASSERT_EQ(take(link.write_and_take(1, 2, "bgr8", 3, 80)), "");
  EXPECT_TRUE(landed);
  EXPECT_EQ(out.mat.datastart, block);
  EXPECT_EQ(cv::norm(out.mat, counting(1, 2, CV_8UC3, 80), cv::NORM_INF), 0.0);
  // Pixels of two bytes: the block's size is counted in bytes, as the data's is.
  ASSERT_EQ(take(link.write_and_take(3, 4, "mono16", 2, 90)), "");
  ASSERT_EQ(take(link.write_and_take(3, 4, "mono16", 2, 100)), "");
  EXPECT_TRUE(landed);
  EXPECT_EQ(out.mat.type(), CV_16UC1);
  EXPECT_EQ(out.encoding, "mono16");
  EXPECT_EQ(cv::norm(out.mat, counting(3, 4, CV_16UC1, 100), cv::NORM_INF), 0.0);
}

// The serialized bytes of `sd`, as Cyclone DDS holds them.
std::pair<const std::uint8_t*, std::size_t> serialized(ddsi_serdata* sd) {
  ddsrt_iovec_t ref{};
  ddsi_serdata* held = ddsi_serdata_to_ser_ref(sd, 0, ddsi_serdata_size(sd), &ref);
  std::pair<const std::uint8_t*, std::size_t> bytes{static_cast<const std::uint8_t*>(ref.iov_base),
                                                    ref.iov_len};
  ddsi_serdata_to_ser_unref(held, &ref);
  return bytes;
}

// An image as Kestrel and ROS 2 write it is not copied: its Mat views the pixels inside the
// sample's serialized bytes and keeps the sample until the last Mat that shares them goes
// (under ASan a view that outlived it, or a sample never given back, fails the test).
TEST(DdsImage, ASerializedSampleIsViewedInPlaceUntilItsLastViewGoes) {
  SerializedImages link(81);
  kestrel::Image out;
  ddsi_serdata* sd = link.write_and_take(32, 32, "mono8", 1, 10);
  ASSERT_NE(sd, nullptr);
  dds::ImageView v;
  ASSERT_TRUE(dds::view_serdata(*sd, 1 << 20, out, v));
  EXPECT_EQ(v.why, "");
  EXPECT_TRUE(v.numbered);
  EXPECT_EQ(v.header.seq, 7u);  // "cam#7"
  {
    dds::Received<sensor_msgs_msg_dds__Image_> copied;
    kestrel::Image elsewhere;
    ASSERT_EQ(dds::from_serdata(*sd, 1 << 20, copied, elsewhere), "");
    EXPECT_EQ(v.bytes, dds::wire_size(copied.msg));  // counted as the copying path counts it
  }
  EXPECT_EQ(out.encoding, "mono8");
  EXPECT_TRUE(dds::is_sample_view(out.mat));
  EXPECT_TRUE(out.mat.isContinuous());
  EXPECT_EQ(cv::norm(out.mat, counting(32, 32, CV_8UC1, 10), cv::NORM_INF), 0.0);
  const auto [bytes, size] = serialized(sd);
  EXPECT_GE(out.mat.data, bytes);
  EXPECT_LE(out.mat.data + 32 * 32, bytes + size);  // the pixels, where the sample holds them
  // The take's reference: the view keeps the sample.
  ddsi_serdata_unref(sd);
  cv::Mat shared = out.mat;
  out.mat.release();
  EXPECT_EQ(cv::norm(shared, counting(32, 32, CV_8UC1, 10), cv::NORM_INF), 0.0);
  EXPECT_FALSE(dds::is_sample_view(cv::Mat(shared.clone())));  // a copy is a block of its own
  // A pooled Image that held the view gives it up before it is filled again.
  kestrel::Image pooled;
  pooled.mat = shared;
  shared.release();
  kestrel::Recycle<kestrel::Image>::prepare(pooled);
  EXPECT_TRUE(pooled.mat.empty());

  // Pixels of two and three bytes, aligned as the stream has them, are viewed too.
  for (auto [enc, elem, type] : {std::tuple{"mono16", 2, CV_16UC1}, {"bgr8", 3, CV_8UC3}}) {
    sd = link.write_and_take(3, 4, enc, elem, 90);
    ASSERT_NE(sd, nullptr);
    ASSERT_TRUE(dds::view_serdata(*sd, 1 << 20, out, v)) << enc;
    ddsi_serdata_unref(sd);
    EXPECT_EQ(v.why, "") << enc;
    EXPECT_EQ(out.encoding, enc);
    EXPECT_TRUE(dds::is_sample_view(out.mat)) << enc;
    EXPECT_EQ(cv::norm(out.mat, counting(3, 4, type, 90), cv::NORM_INF), 0.0) << enc;
  }
}

// An unusable image says why and leaves the image as it was; rows with padding are not
// viewed (false: from_serdata copies them), and from_serdata never writes into a view.
TEST(DdsImage, AViewIsRefusedForABadImageOrPaddedRowsAndNeverWrittenInto) {
  SerializedImages link(82);
  kestrel::Image out;
  dds::ImageView v;
  ddsi_serdata* sd = link.write_and_take(1, 2, "bgr8", 3, 40);
  ASSERT_NE(sd, nullptr);
  ASSERT_TRUE(dds::view_serdata(*sd, 1 << 20, out, v));
  ddsi_serdata_unref(sd);
  const cv::Mat kept = out.mat;  // the view, shared
  sd = link.write_and_take(1, 2, "bgr8", 3, 0, 1);
  ASSERT_TRUE(dds::view_serdata(*sd, 1 << 20, out, v));
  ddsi_serdata_unref(sd);
  EXPECT_EQ(v.why, "oversized: data holds 7 bytes, height x step needs 6");
  EXPECT_EQ(out.mat.data, kept.data);  // as it was
  sd = link.write_and_take(1, 2, "rgb9", 3, 0);
  ASSERT_TRUE(dds::view_serdata(*sd, 1 << 20, out, v));
  ddsi_serdata_unref(sd);
  EXPECT_EQ(v.why, "encoding 'rgb9' is not one Kestrel has");
  sd = link.write_and_take(1, 2, "bgr8", 3, 0);
  ASSERT_TRUE(dds::view_serdata(*sd, 4, out, v));
  ddsi_serdata_unref(sd);
  EXPECT_EQ(v.why, "height x step is 6 bytes, over max_bytes 4");

  // Two rows of two bgr8 pixels and a byte of padding each: copied row by row.
  sd = link.write_and_take(2, 2, "bgr8", 3, 60, 0, 1);
  EXPECT_FALSE(dds::view_serdata(*sd, 1 << 20, out, v));
  EXPECT_EQ(out.mat.data, kept.data);  // nothing changed
  dds::Received<sensor_msgs_msg_dds__Image_> r;
  EXPECT_EQ(dds::from_serdata(*sd, 1 << 20, r, out), "");
  ddsi_serdata_unref(sd);
  EXPECT_FALSE(dds::is_sample_view(out.mat));
  EXPECT_EQ(out.mat.at<cv::Vec3b>(1, 0), cv::Vec3b(67, 68, 69));  // the second row's first
  EXPECT_EQ(cv::norm(kept, counting(1, 2, CV_8UC3, 40), cv::NORM_INF), 0.0);  // untouched
}

TEST(DdsTwist, UsesRos2sAxesOnTheWire) {
  geometry_msgs_msg_dds__Twist_ t{};
  dds::to_ros(kestrel::VelocitySetpoint{1.5, 0.25, -0.5, 0.3}, t);
  EXPECT_EQ(t.linear.x, 1.5);    // forward
  EXPECT_EQ(t.linear.y, -0.25);  // right is -left
  EXPECT_EQ(t.linear.z, 0.5);    // down is -up
  EXPECT_EQ(t.angular.x, 0.0);
  EXPECT_EQ(t.angular.y, 0.0);
  EXPECT_EQ(t.angular.z, -0.3);  // clockwise is -counter-clockwise
  auto back = dds::from_ros(t);
  EXPECT_EQ(back.vx, 1.5);
  EXPECT_EQ(back.vy, 0.25);
  EXPECT_EQ(back.vz, -0.5);
  EXPECT_EQ(back.yaw_rate, 0.3);
}

TEST(DdsDetections, EachItemIsADetection2DWithOneHypothesis) {
  kestrel::Detections in;
  in.items.push_back({0, "cap", 0.875f, cv::Rect2f(10, 20, 30, 40)});
  in.items.push_back({3, "", 0.5f, cv::Rect2f(1.5f, 2.5f, 4, 6)});
  std::string storage;
  std_msgs_msg_dds__Header_ h{};
  dds::write_header({5, kestrel::now_ns()}, "cam", storage, h);
  dds::DetectionsStorage keep;
  vision_msgs_msg_dds__Detection2DArray_ m{};
  dds::to_ros(in, h, keep, m);
  ASSERT_EQ(m.detections._length, 2u);
  const auto& d = m.detections._buffer[0];
  EXPECT_STREQ(d.header.frame_id, "cam#5");
  ASSERT_EQ(d.results._length, 1u);
  EXPECT_STREQ(d.results._buffer[0].hypothesis.class_id, "0");
  EXPECT_DOUBLE_EQ(d.results._buffer[0].hypothesis.score, 0.875);
  EXPECT_EQ(d.results._buffer[0].pose.pose.orientation.w, 1.0);
  EXPECT_EQ(d.bbox.center.position.x, 25.0);
  EXPECT_EQ(d.bbox.center.position.y, 40.0);
  EXPECT_EQ(d.bbox.center.theta, 0.0);
  EXPECT_EQ(d.bbox.size_x, 30.0);
  EXPECT_EQ(d.bbox.size_y, 40.0);
  EXPECT_STREQ(d.id, "cap");
  kestrel::Detections out;
  dds::from_ros(m, out);
  ASSERT_EQ(out.items.size(), 2u);
  for (std::size_t i = 0; i < 2; ++i) {
    EXPECT_EQ(out.items[i].label, in.items[i].label);
    EXPECT_EQ(out.items[i].name, in.items[i].name);
    EXPECT_EQ(out.items[i].score, in.items[i].score);
    EXPECT_EQ(out.items[i].box, in.items[i].box);
  }
}

TEST(DdsWire, SizesFollowXcdr1Alignment) {
  geometry_msgs_msg_dds__Twist_ t{};
  EXPECT_EQ(dds::wire_size(t), 4u + 48u);
  // Header: sec, nanosec, then "a#1" as length + 4 bytes = 16; six doubles from 16.
  geometry_msgs_msg_dds__TwistStamped_ ts{};
  char id[] = "a#1";
  ts.header.frame_id = id;
  EXPECT_EQ(dds::wire_size(ts), 4u + 16u + 48u);
  // Header 16, height 20, width 24, "mono8" 24+4+6 = 34, is_bigendian 35, step 36-40, data
  // length 44, 6 bytes 50.
  sensor_msgs_msg_dds__Image_ im{};
  char enc[] = "mono8";
  im.header.frame_id = id;
  im.encoding = enc;
  im.data._length = 6;
  EXPECT_EQ(dds::wire_size(im), 4u + 50u);
}

// A publisher and a subscriber in this process: one participant, local delivery.
TEST(DdsNodes, AnImageArrivesWithItsPixelsSequenceNumberAndCaptureTime) {
  auto params = link_params(61, "test/image", "sensor_msgs/msg/Image");
  Harness sub("dds_subscribe", with(params, {{"wait_s", 0.05}}));
  sub.process();  // its reader exists before the first write
  Harness pub("dds_publish", with(params, {{"wait_readers", 1}, {"frame_id", "cam"}}));
  kestrel::Image frame{pattern(144, 176, CV_8UC1), "mono8"};
  const std::int64_t captured = kestrel::now_ns() - 2'000'000;
  for (std::uint64_t seq : {7u, 8u, 11u}) {
    pub.set_header({seq, captured + static_cast<std::int64_t>(seq)});
    pub.input("image", frame);
    pub.process();
  }
  ASSERT_EQ(tick_until(sub, "image", 3), 3u);
  auto packets = sub.packets("image");
  EXPECT_EQ(packets[0].header.seq, 7u);
  EXPECT_EQ(packets[2].header.seq, 11u);
  EXPECT_NEAR(static_cast<double>(packets[0].header.capture_ns - (captured + 7)), 0.0, 1e6);
  auto img = packets[0].as<kestrel::Image>();
  EXPECT_EQ(img->encoding, "mono8");
  EXPECT_EQ(cv::norm(img->mat, frame.mat, cv::NORM_INF), 0.0);
  sub.stop();  // the metrics are published at most every 50 ms, and at stop
  pub.stop();
  auto pm = pub.metrics();
  EXPECT_EQ(pm["samples"], 3);
  EXPECT_EQ(pm["readers"], 0);  // the subscriber stopped first
  // "cam#7\0" (and "cam#11\0") end the header at 18 (19), so height starts at 20: then as
  // in DdsWire, 4 bytes further on.
  EXPECT_EQ(pm["bytes"], 3 * (4 + 48 + 176 * 144));
  auto sm = sub.metrics();
  EXPECT_EQ(sm["samples"], 3);
  EXPECT_EQ(sm["lost"], 2);  // 9 and 10 never came
  EXPECT_EQ(sm["bad"], 0);
  EXPECT_EQ(sm["publishers"], 1);
}

// A batching publisher holds a sample while packets wait behind it (Context::queued() > 0) and
// sends what it holds with the write of the last: each sample still arrives, in order. With
// batch off, nothing is held. The node's decisions only: a reader in the writer's process
// gets each sample inside dds_write, batch or not (DdsBatching, in dds_mission_test, counts
// the datagrams between two processes).
TEST(DdsNodes, ABatchingPublisherHoldsSamplesOnlyWhilePacketsWaitBehindThem) {
  for (bool batch : {true, false}) {
    SCOPED_TRACE(batch ? "batch" : "no batch");
    auto params = link_params(batch ? 68 : 69, "test/batch", "sensor_msgs/msg/Image");
    Harness sub("dds_subscribe", with(params, {{"wait_s", 0.05}}));
    sub.process();
    Harness pub("dds_publish", with(params, {{"wait_readers", 1}, {"batch", batch}}));
    kestrel::Image frame{pattern(24, 32, CV_8UC1), "mono8"};
    for (std::uint64_t seq = 1; seq <= 4; ++seq) {
      pub.set_header({seq, kestrel::now_ns()});
      pub.set_queued(seq == 2 || seq == 3 ? 4 - seq : 0);  // packets wait behind 2 and 3
      pub.input("image", frame);
      pub.process();
    }
    ASSERT_EQ(tick_until(sub, "image", 4), 4u);
    auto packets = sub.packets("image");
    for (std::size_t i = 0; i < packets.size(); ++i) EXPECT_EQ(packets[i].header.seq, i + 1);
    sub.stop();
    pub.stop();
    auto m = pub.metrics();
    EXPECT_EQ(m["samples"], 4);
    EXPECT_EQ(m["batched"], batch ? 2 : 0);
  }
}

// Writes back to back, nothing queued: once their mean gap is under half the linger they are
// held for the next ones, and every one still arrives, in order (a reader in the writer's
// own process gets each inside dds_write; DdsBatching counts the datagrams between two).
// Without a linger none is held.
TEST(DdsNodes, ABatchingPublisherWhoseWritesComeFastLingers) {
  for (double linger_us : {1e6, 0.0}) {
    SCOPED_TRACE(linger_us);
    auto params = link_params(linger_us > 0 ? 58 : 59, "test/linger", "sensor_msgs/msg/Image");
    Harness sub("dds_subscribe", with(params, {{"wait_s", 0.05}, {"queue", 64}}));
    sub.process();
    Harness pub("dds_publish", with(params, {{"wait_readers", 1}, {"linger_us", linger_us}}));
    kestrel::Image frame{pattern(24, 32, CV_8UC1), "mono8"};
    constexpr std::uint64_t kFrames = 40;
    for (std::uint64_t seq = 1; seq <= kFrames; ++seq) {
      pub.set_header({seq, kestrel::now_ns()});
      pub.input("image", frame);
      pub.process();
    }
    ASSERT_EQ(tick_until(sub, "image", kFrames), kFrames);
    auto packets = sub.packets("image");
    for (std::size_t i = 0; i < packets.size(); ++i) EXPECT_EQ(packets[i].header.seq, i + 1);
    sub.stop();
    pub.stop();
    auto m = pub.metrics();
    EXPECT_EQ(m["samples"], kFrames);
    EXPECT_EQ(m["batched"], 0);
    // The mean gap starts at the linger (1 s) and falls below half of it by the seventh
    // write, so 34 are held (a hold half a period old, 0.5 s, would be flushed).
    if (linger_us > 0) {
      EXPECT_GE(m["lingered"].get<int>(), 30);
    } else {
      EXPECT_EQ(m["lingered"], 0);
    }
  }
}

// Samples are taken as they arrive and wait for the node's tick: a node slower than its
// publisher gets the newest `queue` of them, and the rest count as dropped.
TEST(DdsNodes, ASlowSubscriberGetsTheNewestQueueAndCountsTheRestDropped) {
  auto params = link_params(67, "test/slow", "sensor_msgs/msg/Image", {{"queue", 2}});
  Harness sub("dds_subscribe", with(params, {{"wait_s", 0.05}}));
  sub.process();
  Harness pub("dds_publish", with(params, {{"wait_readers", 1}}));
  kestrel::Image frame{pattern(24, 32, CV_8UC1), "mono8"};
  for (std::uint64_t seq = 1; seq <= 5; ++seq) {
    pub.set_header({seq, kestrel::now_ns()});
    pub.input("image", frame);
    pub.process();
  }
  // A reader in the writer's process gets each sample inside dds_write, on the writer's
  // thread (Cyclone DDS 0.10's local delivery): all five are in the inbox before the tick.
  pub.stop();
  // The last sample put is never the one dropped, so the stream ends on seq 5.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(20);
  while ((sub.packets("image").empty() || sub.packets("image").back().header.seq != 5) &&
         std::chrono::steady_clock::now() < deadline)
    sub.process();
  auto packets = sub.packets("image");
  ASSERT_FALSE(packets.empty());
  EXPECT_EQ(packets.back().header.seq, 5u);
  for (std::size_t i = 1; i < packets.size(); ++i)
    EXPECT_GT(packets[i].header.seq, packets[i - 1].header.seq);
  EXPECT_EQ(cv::norm(packets.back().as<kestrel::Image>()->mat, frame.mat, cv::NORM_INF), 0.0);
  sub.stop();
  auto m = sub.metrics();
  EXPECT_EQ(m["samples"].get<std::size_t>(), packets.size());
  EXPECT_EQ(m["samples"].get<int>() + m["dropped"].get<int>(), 5);
  EXPECT_EQ(m["dropped"], 3);  // none was emitted before all five had come: 4 and 5 are kept
  EXPECT_EQ(packets.front().header.seq, 4u);
  EXPECT_GT(m["receive_thread_s"].get<double>(), 0.0);  // five conversions took some time
}

TEST(DdsNodes, TwistAndDetectionsTravelField_by_field) {
  auto tw = link_params(62, "test/cmd_vel", "geometry_msgs/msg/Twist");
  auto dt = link_params(62, "test/detections", "vision_msgs/msg/Detection2DArray");
  Harness tsub("dds_subscribe", with(tw, {{"wait_s", 0.05}}));
  Harness dsub("dds_subscribe",
               with(dt, {{"wait_s", 0.05}, {"frame_width", 176}, {"frame_height", 144}}));
  tsub.process();
  dsub.process();
  Harness tpub("dds_publish", with(tw, {{"wait_readers", 1}}));
  Harness dpub("dds_publish", with(dt, {{"wait_readers", 1}}));
  tpub.input("velocity", kestrel::VelocitySetpoint{0.5, -0.25, 0.125, -0.75});
  tpub.process();
  kestrel::Detections dets;
  dets.items.push_back({0, "cap", 0.9f, cv::Rect2f(30, 40, 70, 70)});
  dpub.set_header({42, kestrel::now_ns()});
  dpub.input("detections", dets);
  dpub.process();
  ASSERT_EQ(tick_until(tsub, "velocity", 1), 1u);
  ASSERT_EQ(tick_until(dsub, "detections", 1), 1u);
  auto v = tsub.outputs<kestrel::VelocitySetpoint>("velocity")[0];
  EXPECT_EQ(v->vx, 0.5);
  EXPECT_EQ(v->vy, -0.25);
  EXPECT_EQ(v->vz, 0.125);
  EXPECT_EQ(v->yaw_rate, -0.75);
  EXPECT_EQ(tsub.packets("velocity")[0].header.seq, 0u);  // a Twist has no header: numbered here
  auto d = dsub.outputs<kestrel::Detections>("detections")[0];
  EXPECT_EQ(dsub.packets("detections")[0].header.seq, 42u);
  EXPECT_EQ(d->frame_size, cv::Size(176, 144));
  ASSERT_EQ(d->items.size(), 1u);
  EXPECT_EQ(d->items[0].label, 0);
  EXPECT_EQ(d->items[0].name, "cap");
  EXPECT_FLOAT_EQ(d->items[0].score, 0.9f);
  EXPECT_EQ(d->items[0].box, cv::Rect2f(30, 40, 70, 70));
  for (Harness* h : {&tpub, &dpub, &tsub, &dsub}) h->stop();
}

TEST(DdsNodes, APublisherThatPublishesWhatItIsNotWiredForSaysWhichInput) {
  Harness pub("dds_publish", link_params(63, "test/x", "geometry_msgs/msg/Twist"));
  pub.input("image", kestrel::Image{pattern(2, 2, CV_8UC1), "mono8"});
  try {
    pub.process();
    FAIL();
  } catch (const kestrel::Error& e) {
    EXPECT_NE(std::string(e.what()).find("from input 'velocity', which got no packet"),
              std::string::npos)
        << e.what();
  }
  pub.stop();
}

// A raw writer of this test's own on the subscriber's topic: what a faulty peer could send.
class RawWriter {
 public:
  RawWriter(int domain, const std::string& topic, dds::Message m) {
    dds::Link l;
    l.domain = domain;
    l.ros_topic = topic;
    l.topic = dds::topic_name(topic);
    l.message = m;
    topic_.emplace(l);
    writer_ = topic_->endpoint(l.qos, dds::End::kWriter);
  }
  ~RawWriter() { dds_delete(writer_); }
  void write(const void* sample) { EXPECT_EQ(dds_write(writer_, sample), DDS_RETCODE_OK); }
  void wait_for_reader() {
    for (int i = 0; i < 2000; ++i) {
      dds_publication_matched_status_t st{};
      dds_get_publication_matched_status(writer_, &st);
      if (st.current_count > 0) return;
      dds_sleepfor(DDS_MSECS(10));
    }
    FAIL() << "no reader matched";
  }

 private:
  std::optional<dds::Topic> topic_;
  dds_entity_t writer_ = 0;
};

TEST(DdsNodes, BadImagesAreCountedAndTheStreamGoesOn) {
  Harness sub("dds_subscribe", link_params(64, "test/bad", "sensor_msgs/msg/Image",
                                           {{"wait_s", 0.05}, {"max_bytes", 1000}}));
  sub.process();
  RawWriter w(64, "test/bad", dds::Message::kImage);
  w.wait_for_reader();
  std::vector<std::uint8_t> data(4000, 7);
  char mono[] = "mono8", id[] = "peer#0";
  sensor_msgs_msg_dds__Image_ m{};
  m.header.frame_id = id;
  m.encoding = mono;
  m.width = m.height = m.step = 10;
  m.data._buffer = data.data();
  m.data._length = 99;  // truncated
  w.write(&m);
  m.data._length = 61;  // oversized
  w.write(&m);
  m.width = m.height = m.step = 40;  // 1600 bytes: over max_bytes
  m.data._length = 1600;
  w.write(&m);
  m.width = m.height = m.step = 10;
  m.data._length = 100;  // good
  w.write(&m);
  ASSERT_EQ(tick_until(sub, "image", 1), 1u);
  EXPECT_EQ(sub.outputs<kestrel::Image>("image")[0]->mat.at<std::uint8_t>(9, 9), 7);
  sub.stop();
  auto metrics = sub.metrics();
  EXPECT_EQ(metrics["bad"], 3);
  EXPECT_EQ(metrics["samples"], 1);
}

TEST(DdsNodes, APublisherThatGoesAwayIsAGapOrTheEnd) {
  auto twist = [](double vx) {
    geometry_msgs_msg_dds__Twist_ t{};
    t.linear.x = vx;
    return t;
  };
  // on_lost wait: the gap is counted and the next publisher's samples are taken.
  Harness sub("dds_subscribe", link_params(65, "test/gap", "geometry_msgs/msg/Twist",
                                           {{"wait_s", 0.05}, {"on_lost", "wait"}}));
  sub.process();
  {
    RawWriter w(65, "test/gap", dds::Message::kTwist);
    w.wait_for_reader();
    auto t = twist(1.0);
    w.write(&t);
    ASSERT_EQ(tick_until(sub, "velocity", 1), 1u);
  }
  for (int i = 0; i < 400 && sub.metrics()["gaps"] != 1; ++i) sub.process();
  EXPECT_EQ(sub.metrics()["publishers"], 0);
  EXPECT_EQ(sub.metrics()["gaps"], 1);
  EXPECT_FALSE(sub.ended());
  {
    RawWriter w(65, "test/gap", dds::Message::kTwist);
    w.wait_for_reader();
    auto t = twist(2.0);
    w.write(&t);
    ASSERT_EQ(tick_until(sub, "velocity", 2), 2u);
  }
  EXPECT_EQ(sub.outputs<kestrel::VelocitySetpoint>("velocity")[1]->vx, 2.0);
  sub.stop();
  EXPECT_GT(sub.metrics()["gap_s"].get<double>(), 0.0);

  // on_lost end: what came is taken, then the stream ends.
  Harness ends("dds_subscribe", link_params(65, "test/end", "geometry_msgs/msg/Twist",
                                            {{"wait_s", 0.05}}));
  ends.process();
  {
    RawWriter w(65, "test/end", dds::Message::kTwist);
    w.wait_for_reader();
    for (double vx : {1.0, 2.0, 3.0}) {
      auto t = twist(vx);
      w.write(&t);
    }
  }
  tick_until(ends, "velocity", 4);
  EXPECT_TRUE(ends.ended());
  EXPECT_EQ(ends.outputs<kestrel::VelocitySetpoint>("velocity").size(), 3u);
  ends.stop();
  EXPECT_EQ(ends.metrics()["gaps"], 1);
}

TEST(DdsNodes, AWriterOfAnotherTypeOnTheTopicIsCountedNotTaken) {
  Harness sub("dds_subscribe", link_params(66, "test/typed", "sensor_msgs/msg/Image",
                                           {{"wait_s", 0.05}}));
  sub.process();
  // Another participant (as another process would be) writes Twists on the image topic.
  dds_entity_t other = dds_create_participant(66, nullptr, nullptr);
  ASSERT_GT(other, 0);
  dds_entity_t topic =
      dds_create_topic(other, &geometry_msgs_msg_dds__Twist__desc, "rt/test/typed", nullptr, nullptr);
  ASSERT_GT(topic, 0);
  dds_entity_t writer = dds_create_writer(other, topic, nullptr, nullptr);
  ASSERT_GT(writer, 0);
  geometry_msgs_msg_dds__Twist_ t{};
  for (int i = 0; i < 50 && sub.metrics()["inconsistent"] == 0; ++i) {
    dds_write(writer, &t);
    sub.process();
  }
  dds_delete(other);
  sub.stop();
  auto m = sub.metrics();
  EXPECT_GE(m["inconsistent"].get<int>(), 1);
  EXPECT_EQ(m["samples"], 0);
  EXPECT_EQ(m["publishers"], 0);
}

}  // namespace
