#include "kestrel/dds/dds.hpp"

#include <array>
#include <bit>
#include <chrono>
#include <climits>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <kestrel/clock.hpp>
#include <kestrel/error.hpp>
#include <map>
#include <mutex>

#include "dds_loopback_config.hpp"  // generated: kLoopbackConfig, graphs/dds/loopback.xml

namespace kestrel::dds {

namespace {

struct MessageInfo {
  const char* ros_name;
  std::string_view port;
  const dds_topic_descriptor_t* descriptor;
};

const std::array<MessageInfo, 4>& messages() {
  static const std::array<MessageInfo, 4> table{{
      {"sensor_msgs/msg/Image", "image", &sensor_msgs_msg_dds__Image__desc},
      {"geometry_msgs/msg/Twist", "velocity", &geometry_msgs_msg_dds__Twist__desc},
      {"geometry_msgs/msg/TwistStamped", "velocity", &geometry_msgs_msg_dds__TwistStamped__desc},
      {"vision_msgs/msg/Detection2DArray", "detections",
       &vision_msgs_msg_dds__Detection2DArray__desc},
  }};
  return table;
}

// The wall clock minus the steady clock, read back to back: adds to a steady time to give
// the wall time of the same instant.
std::int64_t wall_minus_steady() {
  const std::int64_t steady = kestrel::now_ns();
  const std::int64_t wall = std::chrono::duration_cast<std::chrono::nanoseconds>(
                                std::chrono::system_clock::now().time_since_epoch())
                                .count();
  return wall - steady;
}

// XCDR1 sizes: primitives aligned to their size (8 for doubles), offsets from the start of
// the payload, after the 4-byte encapsulation header.
class CdrSize {
 public:
  void prim(std::size_t n) {
    pos_ = (pos_ + n - 1) / n * n;
    pos_ += n;
  }
  void string(const char* s) {
    prim(4);
    pos_ += (s ? std::strlen(s) : 0) + 1;
  }
  void bytes(std::size_t n) {
    prim(4);
    pos_ += n;
  }
  void header(const std_msgs_msg_dds__Header_& h) {
    prim(4);
    prim(4);
    string(h.frame_id);
  }
  std::size_t total() const { return 4 + pos_; }

 private:
  std::size_t pos_ = 0;
};

// Reads XCDR1 little-endian from a sample's serialized form in place: primitives aligned to
// their size from the start of the payload, strings and byte sequences as a length and the
// bytes (a string's with its NUL). A read past the end, or a string without its NUL, makes
// ok() false; what it read then is not to be used.
class CdrReader {
 public:
  CdrReader(const unsigned char* payload, std::size_t size) : p_(payload), size_(size) {}
  std::uint32_t u32() {
    std::uint32_t v = 0;
    if (const unsigned char* at = take(4, 4)) std::memcpy(&v, at, 4);
    return v;
  }
  std::uint8_t u8() {
    const unsigned char* at = take(1, 1);
    return at ? *at : 0;
  }
  const char* string() {
    const std::uint32_t n = u32();
    const unsigned char* at = n > 0 ? take(n, 1) : nullptr;
    if (!at || at[n - 1] != '\0') return fail();
    return reinterpret_cast<const char*>(at);
  }
  const unsigned char* bytes(std::uint32_t& n) {
    n = u32();
    return take(n, 1);
  }
  bool ok() const { return ok_; }

 private:
  const unsigned char* take(std::size_t n, std::size_t align) {
    const std::size_t at = (pos_ + align - 1) / align * align;
    if (!ok_ || at > size_ || n > size_ - at) return fail();
    pos_ = at + n;
    return p_ + at;
  }
  std::nullptr_t fail() {
    ok_ = false;
    return nullptr;
  }
  const unsigned char* p_;
  std::size_t size_, pos_ = 0;
  bool ok_ = true;
};

// A cv::Mat's hold on a received sample: the reference on its serdata that the Mat's pixels
// live in, given back when the last Mat sharing them goes.
struct SerdataHold : cv::UMatData {
  SerdataHold(const cv::MatAllocator* a, ddsi_serdata* sd, const ddsrt_iovec_t& iov,
              std::shared_ptr<const Participant> d)
      : cv::UMatData(a), serdata(sd), ref(iov), domain(std::move(d)) {}
  ~SerdataHold() { ddsi_serdata_to_ser_unref(serdata, &ref); }
  SerdataHold(const SerdataHold&) = delete;
  SerdataHold& operator=(const SerdataHold&) = delete;
  ddsi_serdata* serdata;
  ddsrt_iovec_t ref;
  std::shared_ptr<const Participant> domain;  // goes after the sample: see view_serdata
};

// What the Mats of image views are made with: they are only ever released, never allocated
// (a create() of another size or type goes to OpenCV's own allocator, since the Mat names
// none; one of the same would keep the view, so the views are marked USER_ALLOCATED, which
// release_if_shared drops before a pooled Image is filled again).
class SerdataAllocator final : public cv::MatAllocator {
 public:
  cv::UMatData* allocate(int, const int*, int, void*, std::size_t*, cv::AccessFlag,
                         cv::UMatUsageFlags) const override {
    CV_Error(cv::Error::StsNotImplemented, "a view of a received DDS sample allocates nothing");
  }
  bool allocate(cv::UMatData*, cv::AccessFlag, cv::UMatUsageFlags) const override {
    CV_Error(cv::Error::StsNotImplemented, "a view of a received DDS sample allocates nothing");
  }
  void deallocate(cv::UMatData* u) const override { delete static_cast<SerdataHold*>(u); }
};

const SerdataAllocator& serdata_allocator() {
  static const SerdataAllocator* a = new SerdataAllocator;  // Mats may outlive statics
  return *a;
}

}  // namespace

const std::vector<std::string>& message_names() {
  static const std::vector<std::string> names = [] {
    std::vector<std::string> v;
    for (const auto& m : messages()) v.emplace_back(m.ros_name);
    return v;
  }();
  return names;
}

Message message_of(std::string_view ros_name) {
  const auto& table = messages();
  for (std::size_t i = 0; i < table.size(); ++i)
    if (ros_name == table[i].ros_name) return static_cast<Message>(i);
  std::string known;
  for (const auto& m : table) known += std::string(known.empty() ? "" : ", ") + m.ros_name;
  throw Error(ErrorCode::kParam,
              "unknown message '" + std::string(ros_name) + "'; known: " + known);
}

std::string_view port_of(Message m) { return messages()[static_cast<std::size_t>(m)].port; }

const dds_topic_descriptor_t* descriptor(Message m) {
  return messages()[static_cast<std::size_t>(m)].descriptor;
}

std::string topic_name(std::string_view ros_topic) {
  while (!ros_topic.empty() && ros_topic.front() == '/') ros_topic.remove_prefix(1);
  if (ros_topic.empty()) throw Error(ErrorCode::kParam, "topic is empty");
  for (char c : ros_topic) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') ||
                    c == '_' || c == '/';
    if (!ok) {
      throw Error(ErrorCode::kParam, "topic '" + std::string(ros_topic) + "' has '" +
                                         std::string(1, c) +
                                         "': ROS 2 names take letters, digits, '_' and '/'");
    }
  }
  if (ros_topic.back() == '/' || ros_topic.find("//") != std::string_view::npos)
    throw Error(ErrorCode::kParam, "topic '" + std::string(ros_topic) + "' has an empty part");
  return "rt/" + std::string(ros_topic);
}

// ---------------------------------------------------------------------------------------------
// Participants

namespace {

struct Registry {
  std::mutex mutex;
  std::map<int, std::weak_ptr<Participant>> open;
  std::map<int, std::string> keys;  // the configuration each open domain was made with
};

Registry& registry() {
  static Registry* r = new Registry;  // never destroyed: participants may outlive statics
  return *r;
}

}  // namespace

std::shared_ptr<Participant> Participant::open(int domain, const std::string& config) {
  Registry& r = registry();
  std::lock_guard lock(r.mutex);
  const char* uri = std::getenv("CYCLONEDDS_URI");
  std::string key = !config.empty()            ? "file " + config
                    : (uri && *uri)            ? std::string("CYCLONEDDS_URI")
                                               : std::string("loopback (built in)");
  if (auto it = r.open.find(domain); it != r.open.end()) {
    if (auto p = it->second.lock()) {
      if (r.keys[domain] != key) {
        throw Error(ErrorCode::kParam, "DDS domain " + std::to_string(domain) +
                                           " is already open in this process with " +
                                           r.keys[domain] + ", not " + key +
                                           ": one configuration per domain");
      }
      return p;
    }
  }
  dds_entity_t domain_entity = 0;
  if (key != "CYCLONEDDS_URI") {
    std::string xml = config.empty() ? std::string(kLoopbackConfig) : "file://" + config;
    domain_entity = dds_create_domain(static_cast<dds_domainid_t>(domain), xml.c_str());
    if (domain_entity < 0) {
      throw Error(ErrorCode::kParam, "cannot make DDS domain " + std::to_string(domain) +
                                         " from " + key + ": " + retcode(domain_entity) +
                                         " (Cyclone DDS logs why on stderr)");
    }
  }
  dds_entity_t participant =
      dds_create_participant(static_cast<dds_domainid_t>(domain), nullptr, nullptr);
  if (participant < 0) {
    if (domain_entity > 0) dds_delete(domain_entity);
    throw Error(ErrorCode::kNode, "cannot make a DDS participant on domain " +
                                         std::to_string(domain) + " (" + key +
                                         "): " + retcode(participant));
  }
  std::shared_ptr<Participant> p(
      new Participant(domain, domain_entity, participant, key, key));
  r.open[domain] = p;
  r.keys[domain] = key;
  return p;
}

Participant::Participant(int domain, dds_entity_t domain_entity, dds_entity_t participant,
                         std::string key, std::string origin)
    : domain_(domain),
      domain_entity_(domain_entity),
      participant_(participant),
      key_(std::move(key)),
      origin_(std::move(origin)) {}

Participant::~Participant() {
  Registry& r = registry();
  std::lock_guard lock(r.mutex);
  dds_delete(participant_);
  if (domain_entity_ > 0) dds_delete(domain_entity_);
  auto it = r.open.find(domain_);
  if (it != r.open.end() && it->second.expired()) {
    r.open.erase(it);
    r.keys.erase(domain_);
  }
}

dds_qos_t* make_qos(const LinkQos& q, End end) {
  dds_qos_t* qos = dds_create_qos();
  if (q.reliable) {
    dds_qset_reliability(qos, DDS_RELIABILITY_RELIABLE,
                         static_cast<dds_duration_t>(q.max_block_s * 1e9));
    if (end == End::kWriter) {
      dds_qset_history(qos, DDS_HISTORY_KEEP_ALL, 0);
      dds_qset_resource_limits(qos, q.queue, DDS_LENGTH_UNLIMITED, DDS_LENGTH_UNLIMITED);
    } else {
      dds_qset_history(qos, DDS_HISTORY_KEEP_LAST, q.queue);
    }
  } else {
    dds_qset_reliability(qos, DDS_RELIABILITY_BEST_EFFORT, 0);
    dds_qset_history(qos, DDS_HISTORY_KEEP_LAST, 1);
  }
  dds_qset_durability(qos, DDS_DURABILITY_VOLATILE);
  if (q.max_fps > 0) {
    const double period = 1.0 / q.max_fps;
    dds_qset_deadline(qos, static_cast<dds_duration_t>(2 * period * 1e9));
    dds_qset_liveliness(qos, DDS_LIVELINESS_AUTOMATIC,
                        static_cast<dds_duration_t>(std::max(1.0, 10 * period) * 1e9));
  }
  return qos;
}

void describe_link(Spec& s) {
  s.param<std::string>("topic", "", "ROS 2 topic name (DDS topic rt/<topic>)").required();
  s.param<std::string>("message", "sensor_msgs/msg/Image", "ROS 2 message type on the topic")
      .choices({"sensor_msgs/msg/Image", "geometry_msgs/msg/Twist",
                "geometry_msgs/msg/TwistStamped", "vision_msgs/msg/Detection2DArray"});
  s.param<int>("domain", 0, "DDS domain id").range(0, 232);
  s.param<std::filesystem::path>("config", std::filesystem::path(),
                                 "Cyclone DDS configuration file; empty: CYCLONEDDS_URI if set, "
                                 "else loopback only (graphs/dds/loopback.xml)")
      .existing_file();
  s.param<std::string>("policy", "block",
                       "block: reliable, the writer keeps all, the reader the newest queue; "
                       "latest: best effort, keep the newest")
      .choices({"block", "latest"});
  s.param<int>("queue", 8, "samples a reader keeps untaken (policy block)").range(1, 1 << 20);
  s.param<double>("fps", 0.0,
                  "the stream's frame rate (its source's max_fps): a deadline of 2 periods "
                  "and a liveliness lease of 10 (at least 1 s); 0: none. Both ends must agree")
      .range(0, 10000);
}

Link read_link(const Params& p) {
  Link l;
  l.ros_topic = p.get<std::string>("topic");
  l.topic = topic_name(l.ros_topic);
  l.message = message_of(p.get<std::string>("message"));
  l.domain = p.get<int>("domain");
  l.config = p.get<std::filesystem::path>("config").string();
  l.qos.reliable = p.get<std::string>("policy") == "block";
  l.qos.queue = p.get<int>("queue");
  l.qos.max_fps = p.get<double>("fps");
  return l;
}

Topic::Topic(const Link& link)
    : participant_(Participant::open(link.domain, link.config)), name_(link.topic) {
  topic_ = dds_create_topic(participant_->entity(), descriptor(link.message), link.topic.c_str(),
                            nullptr, nullptr);
  if (topic_ < 0) {
    throw Error(ErrorCode::kNode, "cannot make DDS topic '" + link.topic + "' of " +
                                         message_names()[static_cast<std::size_t>(link.message)] +
                                         ": " + retcode(topic_) +
                                         " (another type on that name in this process?)");
  }
}

dds_entity_t Topic::endpoint(const LinkQos& qos, End end, const dds_listener_t* listener) const {
  dds_qos_t* q = make_qos(qos, end);
  dds_entity_t e = 0;
  if (end == End::kWriter) {
    // Cyclone DDS 0.10 has no batching QoS (0.11 has dds_qset_writer_batching): a writer
    // copies its domain's setting when it is made, and dds_write_set_batch() sets that for
    // every domain of the process; a writer already made keeps its copy (seen here: turned
    // on after a writer was made, it did not batch that writer's writes). So it is set as
    // this writer wants while the writer is made, and off again after, under a lock that
    // every Kestrel writer takes. A writer that another library of the process made in that
    // moment would take the setting too, and with batching on would have to flush.
    static std::mutex batch_mutex;
    std::lock_guard lock(batch_mutex);
    dds_write_set_batch(qos.batch);
    e = dds_create_writer(participant(), topic_, q, listener);
    dds_write_set_batch(false);
  } else {
    e = dds_create_reader(participant(), topic_, q, listener);
  }
  dds_delete_qos(q);
  if (e < 0) {
    throw Error(ErrorCode::kNode, std::string("cannot make a DDS ") +
                                      (end == End::kWriter ? "writer" : "reader") + " on '" +
                                      name_ + "': " + retcode(e));
  }
  return e;
}

Topic::~Topic() {
  if (topic_ > 0) dds_delete(topic_);
}

// ---------------------------------------------------------------------------------------------
// Header

void write_header(const PacketHeader& h, const std::string& frame, std::string& frame_id_storage,
                  std_msgs_msg_dds__Header_& out) {
  const std::int64_t wall = h.capture_ns + wall_minus_steady();
  out.stamp.sec = static_cast<std::int32_t>(wall / 1'000'000'000);
  out.stamp.nanosec = static_cast<std::uint32_t>(wall % 1'000'000'000);
  frame_id_storage = frame;
  frame_id_storage += '#';
  frame_id_storage += std::to_string(h.seq);
  out.frame_id = frame_id_storage.data();
}

bool read_header(const std_msgs_msg_dds__Header_& in, PacketHeader& h) {
  const std::int64_t wall =
      std::int64_t{in.stamp.sec} * 1'000'000'000 + std::int64_t{in.stamp.nanosec};
  const std::int64_t offset = wall_minus_steady();
  // An unset stamp (0), or one ahead of this clock, would make nonsense of the latencies:
  // the sample counts as captured now.
  const std::int64_t now = kestrel::now_ns();
  h.capture_ns = (wall <= 0 || wall - offset > now) ? now : wall - offset;
  const char* id = in.frame_id ? in.frame_id : "";
  const char* hash = std::strrchr(id, '#');
  if (!hash || !hash[1]) return false;
  std::uint64_t seq = 0;
  for (const char* c = hash + 1; *c; ++c) {
    if (*c < '0' || *c > '9') return false;
    seq = seq * 10 + static_cast<std::uint64_t>(*c - '0');
  }
  h.seq = seq;
  return true;
}

std::string_view frame_of(const char* frame_id) {
  std::string_view id = frame_id ? frame_id : "";
  auto hash = id.rfind('#');
  return hash == std::string_view::npos ? id : id.substr(0, hash);
}

// ---------------------------------------------------------------------------------------------
// Images

namespace {

struct Encoding {
  std::string_view kestrel, ros;
  int cv_type;
};
constexpr std::array<Encoding, 5> kEncodings{{
    {"bgr8", "bgr8", CV_8UC3},
    {"rgb8", "rgb8", CV_8UC3},
    {"mono8", "mono8", CV_8UC1},
    {"mono16", "mono16", CV_16UC1},
    {"f32", "32FC1", CV_32FC1},
}};

}  // namespace

std::string_view ros_encoding(std::string_view kestrel_encoding) {
  for (const auto& e : kEncodings)
    if (e.kestrel == kestrel_encoding) return e.ros;
  return {};
}

bool kestrel_encoding(std::string_view ros, std::string& encoding, int& cv_type) {
  for (const auto& e : kEncodings) {
    if (e.ros == ros) {
      encoding = e.kestrel;
      cv_type = e.cv_type;
      return true;
    }
  }
  return false;
}

void to_ros(const Image& in, sensor_msgs_msg_dds__Image_& out, cv::Mat& scratch) {
  const cv::Mat* m = &in.mat;
  if (!in.mat.isContinuous()) {
    in.mat.copyTo(scratch);
    m = &scratch;
  }
  std::string_view enc = ros_encoding(in.encoding);
  if (enc.empty()) {
    throw Error(ErrorCode::kNode, "image encoding '" + in.encoding +
                                         "' has no ROS encoding (bgr8, rgb8, mono8, mono16, f32)");
  }
  out.height = static_cast<std::uint32_t>(m->rows);
  out.width = static_cast<std::uint32_t>(m->cols);
  out.encoding = const_cast<char*>(enc.data());  // a literal: null-terminated
  out.is_bigendian = 0;
  out.step = static_cast<std::uint32_t>(m->cols * m->elemSize());
  out.data._length = out.data._maximum = static_cast<std::uint32_t>(m->total() * m->elemSize());
  out.data._buffer = m->data;
  out.data._release = false;
}

namespace {

// Why `in` is unusable as an image of at most `max_bytes`, or "": then its Kestrel encoding,
// OpenCV type, row bytes and data bytes (height x step).
std::string check_image(const sensor_msgs_msg_dds__Image_& in, std::size_t max_bytes,
                        std::string& encoding, int& type, std::size_t& row, std::size_t& need) {
  if (!kestrel_encoding(in.encoding ? in.encoding : "", encoding, type))
    return "encoding '" + std::string(in.encoding ? in.encoding : "") + "' is not one Kestrel has";
  if (in.width > INT_MAX || in.height > INT_MAX) {
    return "the image is " + std::to_string(in.width) + "x" + std::to_string(in.height) +
           ": over OpenCV's largest side";
  }
  if (in.width == 0 || in.height == 0) return "the image is empty (" +
                                                std::to_string(in.width) + "x" +
                                                std::to_string(in.height) + ")";
  row = std::size_t{in.width} * CV_ELEM_SIZE(type);
  if (in.step < row) {
    return "step " + std::to_string(in.step) + " is shorter than a row of " +
           std::to_string(in.width) + " pixels (" + std::to_string(row) + " bytes)";
  }
  need = std::size_t{in.height} * in.step;
  if (need > max_bytes) {
    return "height x step is " + std::to_string(need) + " bytes, over max_bytes " +
           std::to_string(max_bytes);
  }
  if (in.data._length != need) {
    return std::string(in.data._length < need ? "truncated" : "oversized") + ": data holds " +
           std::to_string(in.data._length) + " bytes, height x step needs " +
           std::to_string(need);
  }
  if (in.is_bigendian && CV_ELEM_SIZE1(type) > 1) return "big-endian pixels are not taken";
  return "";
}

}  // namespace

std::string from_ros(const sensor_msgs_msg_dds__Image_& in, std::size_t max_bytes, Image& out) {
  int type = 0;
  std::size_t row = 0, need = 0;
  std::string why = check_image(in, max_bytes, out.encoding, type, row, need);
  if (!why.empty()) return why;
  out.mat.create(static_cast<int>(in.height), static_cast<int>(in.width), type);
  if (in.step == row && out.mat.isContinuous()) {
    std::memcpy(out.mat.data, in.data._buffer, need);  // rows without padding: one copy
  } else {
    for (int y = 0; y < out.mat.rows; ++y)
      std::memcpy(out.mat.ptr(y), in.data._buffer + std::size_t(y) * in.step, row);
  }
  return "";
}

std::string from_serdata(const ddsi_serdata& sd, std::size_t max_bytes,
                         Received<sensor_msgs_msg_dds__Image_>& out, Image& image) {
  auto& m = out.msg;
  cv::Mat& block = image.mat;
  // The block of the frame this Image held last, if the next is likely to be of its size and
  // type; with a row more than that frame, so that a sample of the same size leaves room (one
  // that fills the block may have been cut short). A view this function made of a block's
  // first rows grows back over the block's next row.
  const int rows = block.rows, cols = block.cols, type = block.type();
  // A view of an earlier sample (view_serdata) is that sample's memory, never written into: a
  // block of its own of the same shape takes its place.
  if (is_sample_view(block)) {
    block = cv::Mat();
    if (rows > 0 && cols > 0) block.create(rows, cols, type);
  }
  bool direct = block.dims == 2 && rows > 0 && cols > 0 && block.isContinuous() &&
                (block.total() + cols) * block.elemSize() < UINT32_MAX;  // a sequence's bound
  if (direct) {
    block.adjustROI(0, 1, 0, 0);
    if (block.rows < rows + 1 || !block.isContinuous()) block.create(rows + 1, cols, type);
    m.data._buffer = block.data;
    m.data._maximum = static_cast<std::uint32_t>(block.total() * block.elemSize());
    m.data._length = 0;
    m.data._release = false;
    out.borrowed_data = true;
  }
  bool ok = out.from(sd);
  if (direct && (!ok || m.data._length >= m.data._maximum)) {
    // Cut short at the block's end, perhaps: again, into a buffer of Cyclone DDS's own.
    m.data = {};
    out.borrowed_data = false;
    direct = false;
    block = block.rowRange(0, rows);
    ok = out.from(sd);
  }
  if (!ok) return kNotDeserialised;
  if (!direct) return from_ros(m, max_bytes, image);
  std::string encoding;
  int got_type = 0;
  std::size_t row = 0, need = 0;
  std::string why = check_image(m, max_bytes, encoding, got_type, row, need);
  if (why.empty() && got_type == type && m.width == static_cast<std::uint32_t>(cols) &&
      m.step == row && m.height < static_cast<std::uint32_t>(block.rows)) {
    image.encoding = encoding;
    block = block.rowRange(0, static_cast<int>(m.height));  // the pixels are in place
    return "";
  }
  if (!why.empty()) {
    block = block.rowRange(0, rows);
    return why;
  }
  // Whole in the block, but of another layout: copied out of it into a block of its own.
  Image other;
  why = from_ros(m, max_bytes, other);
  image.mat = other.mat;  // the old block goes once nothing else holds it
  image.encoding = other.encoding;
  m.data._buffer = nullptr;  // into that block: gone
  return why;
}

bool is_sample_view(const cv::Mat& m) { return m.u && m.u->currAllocator == &serdata_allocator(); }

bool view_serdata(const ddsi_serdata& sd, std::size_t max_bytes, Image& image, ImageView& out,
                  std::shared_ptr<const Participant> domain) {
  if constexpr (std::endian::native != std::endian::little) return false;
  const std::uint32_t size = ddsi_serdata_size(&sd);
  if (size < 4) return false;
  ddsrt_iovec_t ref{};
  ddsi_serdata* held = ddsi_serdata_to_ser_ref(&sd, 0, size, &ref);
  const auto* p = static_cast<const unsigned char*>(ref.iov_base);
  // XCDR1, little-endian (CDR_LE, as ROS 2 and Kestrel write it); another is deserialised.
  bool ours = held && ref.iov_len == size && p[0] == 0x00 && p[1] == 0x01;
  sensor_msgs_msg_dds__Image_ m{};
  const unsigned char* pixels = nullptr;
  if (ours) {
    CdrReader r(p + 4, size - 4);
    m.header.stamp.sec = static_cast<std::int32_t>(r.u32());
    m.header.stamp.nanosec = r.u32();
    m.header.frame_id = const_cast<char*>(r.string());
    m.height = r.u32();
    m.width = r.u32();
    m.encoding = const_cast<char*>(r.string());
    m.is_bigendian = r.u8();
    m.step = r.u32();
    pixels = r.bytes(m.data._length);
    ours = r.ok();
  }
  if (!ours) {
    // Not a layout read here (or cut short: Cyclone DDS's deserialiser says how).
    if (held) ddsi_serdata_to_ser_unref(held, &ref);
    return false;
  }
  out.numbered = read_header(m.header, out.header);
  out.bytes = wire_size(m);  // as from_serdata's callers count it (Cyclone's padding not)
  std::string encoding;
  int type = 0;
  std::size_t row = 0, need = 0;
  out.why = check_image(m, max_bytes, encoding, type, row, need);
  // Rows with padding, or pixels of more than a byte off their alignment, are copied into a
  // block of their own (from_serdata): a Mat that views them would be neither continuous nor
  // safe to read as its type on every core.
  if (out.why.empty() && (m.step != row || reinterpret_cast<std::uintptr_t>(pixels) %
                                               static_cast<std::size_t>(CV_ELEM_SIZE1(type)))) {
    ddsi_serdata_to_ser_unref(held, &ref);
    return false;
  }
  if (!out.why.empty()) {
    ddsi_serdata_to_ser_unref(held, &ref);
    return true;  // unusable: the caller drops it, and image is as it was
  }
  // The hold first, so that the sample is given back if the Mat cannot be made.
  auto hold = std::make_unique<SerdataHold>(&serdata_allocator(), held, ref, std::move(domain));
  cv::Mat view(static_cast<int>(m.height), static_cast<int>(m.width), type,
               const_cast<unsigned char*>(pixels), row);
  hold->data = hold->origdata = view.data;
  hold->size = need;
  hold->refcount = 1;
  hold->flags |= cv::UMatData::USER_ALLOCATED;  // Cyclone DDS's memory: see SerdataAllocator
  view.u = hold.release();  // the view now owns the hold; its release gives the sample back
  image.mat = std::move(view);
  image.encoding = std::move(encoding);
  return true;
}

// ---------------------------------------------------------------------------------------------
// Commands and detections

void to_ros(const VelocitySetpoint& in, geometry_msgs_msg_dds__Twist_& out) {
  out.linear = {in.vx, -in.vy, -in.vz};
  out.angular = {0.0, 0.0, -in.yaw_rate};
}

VelocitySetpoint from_ros(const geometry_msgs_msg_dds__Twist_& in) {
  return {in.linear.x, -in.linear.y, -in.linear.z, -in.angular.z};
}

void to_ros(const Detections& in, const std_msgs_msg_dds__Header_& header,
            DetectionsStorage& storage, vision_msgs_msg_dds__Detection2DArray_& out) {
  const std::size_t n = in.items.size();
  storage.items.assign(n, {});
  storage.results.assign(n, {});
  storage.class_ids.resize(n);
  for (std::size_t i = 0; i < n; ++i) {
    const Detection& d = in.items[i];
    storage.class_ids[i] = std::to_string(d.label);
    auto& r = storage.results[i];
    r.hypothesis.class_id = storage.class_ids[i].data();
    r.hypothesis.score = d.score;
    r.pose.pose.orientation.w = 1.0;  // ROS's default quaternion
    auto& item = storage.items[i];
    item.header = header;
    item.results._length = item.results._maximum = 1;
    item.results._buffer = &r;
    item.results._release = false;
    item.bbox.center.position.x = d.box.x + d.box.width / 2.0;
    item.bbox.center.position.y = d.box.y + d.box.height / 2.0;
    item.bbox.size_x = d.box.width;
    item.bbox.size_y = d.box.height;
    item.id = const_cast<char*>(d.name.c_str());
  }
  out.header = header;
  out.detections._length = out.detections._maximum = static_cast<std::uint32_t>(n);
  out.detections._buffer = n ? storage.items.data() : nullptr;
  out.detections._release = false;
}

void from_ros(const vision_msgs_msg_dds__Detection2DArray_& in, Detections& out) {
  out.items.resize(in.detections._length);
  for (std::uint32_t i = 0; i < in.detections._length; ++i) {
    const auto& src = in.detections._buffer[i];
    Detection& d = out.items[i];
    d.label = -1;
    d.score = 0;
    d.name = src.id ? src.id : "";
    if (src.results._length > 0) {
      const auto& h = src.results._buffer[0].hypothesis;
      char* end = nullptr;
      const char* id = h.class_id ? h.class_id : "";
      long label = std::strtol(id, &end, 10);
      if (end != id && *end == '\0') d.label = static_cast<int>(label);
      d.score = static_cast<float>(h.score);
    }
    const double w = src.bbox.size_x, hgt = src.bbox.size_y;
    d.box = cv::Rect2f(static_cast<float>(src.bbox.center.position.x - w / 2),
                       static_cast<float>(src.bbox.center.position.y - hgt / 2),
                       static_cast<float>(w), static_cast<float>(hgt));
  }
}

// ---------------------------------------------------------------------------------------------
// Wire sizes

std::size_t wire_size(const sensor_msgs_msg_dds__Image_& m) {
  CdrSize s;
  s.header(m.header);
  s.prim(4);
  s.prim(4);
  s.string(m.encoding);
  s.prim(1);
  s.prim(4);
  s.bytes(m.data._length);
  return s.total();
}

std::size_t wire_size(const geometry_msgs_msg_dds__Twist_&) {
  CdrSize s;
  for (int i = 0; i < 6; ++i) s.prim(8);
  return s.total();
}

std::size_t wire_size(const geometry_msgs_msg_dds__TwistStamped_& m) {
  CdrSize s;
  s.header(m.header);
  for (int i = 0; i < 6; ++i) s.prim(8);
  return s.total();
}

std::size_t wire_size(const vision_msgs_msg_dds__Detection2DArray_& m) {
  CdrSize s;
  s.header(m.header);
  s.prim(4);
  for (std::uint32_t i = 0; i < m.detections._length; ++i) {
    const auto& d = m.detections._buffer[i];
    s.header(d.header);
    s.prim(4);
    for (std::uint32_t k = 0; k < d.results._length; ++k) {
      s.string(d.results._buffer[k].hypothesis.class_id);
      s.prim(8);
      for (int j = 0; j < 7 + 36; ++j) s.prim(8);  // pose (3 + 4) and its covariance
    }
    for (int j = 0; j < 5; ++j) s.prim(8);  // centre x, y, theta; size x, y
    s.string(d.id);
  }
  return s.total();
}

std::string retcode(dds_return_t rc) {
  return std::string(dds_strretcode(rc)) + " (" + std::to_string(rc) + ")";
}

}  // namespace kestrel::dds
