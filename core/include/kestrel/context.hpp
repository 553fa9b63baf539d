// What a node sees during one process() call.
#pragma once

#include <cstdint>
#include <cstring>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "kestrel/api.hpp"
#include "kestrel/buffer_pool.hpp"
#include "kestrel/log.hpp"
#include "kestrel/packet.hpp"

namespace kestrel {

namespace detail {
struct ContextAccess;
struct NodeShared;
template <class T>
inline constexpr char kScratchKey = 0;  // its address names T among a context's scratch
template <class T>
struct IsSharedPtr : std::false_type {};
template <class T>
struct IsSharedPtr<std::shared_ptr<T>> : std::true_type {};
}  // namespace detail

/// The inputs of the current input set, the outputs a node emits, and the header of the
/// current packet. Made by the executor, one per node, reused for every call; a node that
/// declares Spec::reentrant() may get one per overlapping call (sibling contexts, which share
/// the node's output pools and metrics).
///
/// Ports are named as in the node's Spec; a name that is not declared, or a payload type
/// other than the port's, throws Error naming the node and the port.
class KESTREL_API Context {
 public:
  /// `log` is the node's logger (the one its Params had in configure); null: a new one for
  /// `node_id`, of no type, at the runner's level.
  Context(std::string node_id, const class Spec& spec, std::shared_ptr<NodeLog> log = nullptr);
  ~Context();
  Context(const Context&) = delete;
  Context& operator=(const Context&) = delete;

  /// The payload on input `port` in this set, or null when the port is unwired or (for a
  /// `sync: latest` or back-edge input) nothing has arrived yet.
  /// On an input declared with Spec::input_any, null also when the packet holds another type.
  template <class T>
  std::shared_ptr<const T> input(std::string_view port) const {
    const InputSlot& s = inputs_[find_input(port)];
    if (!same_type(s.type, s.type_seen, type_name<T>())) {
      if (!same(s.type, kAnyType)) fail_port("input", port, type_name<T>());
      return s.packet.template as<T>();
    }
    return s.packet ? std::static_pointer_cast<const T>(s.packet.payload) : nullptr;
  }
  /// The whole packet on input `port` (its header is the producer's).
  const Packet& packet(std::string_view port) const;
  /// Whether input `port` holds a value in this set.
  bool has(std::string_view port) const;

  /// Emits `value` on output `port` with the current header.
  template <class T>
  void emit(std::string_view port, std::shared_ptr<const T> value) {
    emit_payload(output_index(port, type_name<T>()), std::move(value));
  }
  /// Emits an object from reuse() (or any other shared_ptr) once filled: the packet shares
  /// it, so the node must not change it after this call.
  template <class T, class = std::enable_if_t<!std::is_const_v<T>>>
  void emit(std::string_view port, std::shared_ptr<T> value) {
    emit(port, std::shared_ptr<const T>(std::move(value)));
  }
  /// Emits a new payload on output `port`: it is moved (or copied) into an object of the
  /// port's pool, so in steady state the packet allocates nothing of its own.
  template <class T, class = std::enable_if_t<!std::is_pointer_v<std::decay_t<T>> &&
                                              !detail::IsSharedPtr<std::decay_t<T>>::value>>
  void emit(std::string_view port, T&& value) {
    using V = std::decay_t<T>;
    if constexpr (std::is_default_constructible_v<V> && std::is_assignable_v<V&, T&&>) {
      const std::size_t i = output_index(port, type_name<V>());
      std::shared_ptr<V> p = pool(i).template take<V>();
      *p = std::forward<T>(value);
      emit_payload(i, std::move(p));
    } else {
      emit(port, std::shared_ptr<const V>(std::make_shared<V>(std::forward<T>(value))));
    }
  }
  /// An object for output `port` from the port's pool, to fill and then emit with
  /// `emit(port, std::move(ptr))`. It is the object of a packet that every reader has dropped,
  /// with its buffers: a cv::Mat keeps its block when create() asks the same size and type,
  /// a std::vector or Eigen vector its capacity, so a node that emits the same shape every
  /// call allocates nothing in steady state. Its content is stale (the previous user's):
  /// overwrite all of it. Buffers that anything else may still share are dropped first (see
  /// Recycle). The port's type is checked as emit checks it.
  /// @code
  /// auto out = ctx.reuse<kestrel::Image>("mask");
  /// cv::inRange(in->mat, lo_, hi_, out->mat);  // create()s the same size: no allocation
  /// out->encoding = "mono8";
  /// ctx.emit("mask", std::move(out));
  /// @endcode
  template <class T>
  std::shared_ptr<T> reuse(std::string_view port) {
    return pool(output_index(port, type_name<T>())).template take<T>();
  }
  /// Working storage kept between calls: the i-th T of this context, default-constructed on
  /// first use and kept until the context goes. Each overlapping call of a reentrant node has
  /// its own context, so a reentrant node keeps its work buffers here instead of in members.
  /// @code
  /// cv::Mat& gray = ctx.scratch<cv::Mat>();  // the same Mat at every call of this context
  /// @endcode
  template <class T>
  T& scratch(std::size_t i = 0) {
    const void* key = &detail::kScratchKey<T>;
    for (const ScratchSlot& s : scratch_) {
      if (s.key == key && s.index == i) return *static_cast<T*>(s.object);
    }
    auto made = std::make_unique<T>();
    add_scratch(key, i, made.get(), [](void* p) { delete static_cast<T*>(p); });
    return *made.release();
  }
  /// Passes the packet on input `in` to output `out` unchanged (no copy, header kept).
  void forward(std::string_view in, std::string_view out) {
    std::size_t i = find_input(in);
    Packet& p = inputs_[i].packet;
    if (!p) fail_empty(in);
    std::size_t o = output_index(out, p.type);
    emitted_.emplace_back(static_cast<std::uint32_t>(o), std::move(p));
  }
  /// Whether anything consumes output `port` (an edge or a tap): a node may skip the work
  /// of a payload nobody reads.
  bool connected(std::string_view port) const { return outputs_[find_output(port)].connected; }

  /// Header of the packet being processed: for a source, the tick's; otherwise the input set's.
  const PacketHeader& header() const { return header_; }
  /// Input sets known to wait for this node behind the one being processed: at least that
  /// many are queued (more may have come since the executor looked). 0 for a source, for a
  /// node of several matched inputs (whose queued packets may not pair up) and for a
  /// reentrant one (whose calls may take them side by side). Under the sequential executor
  /// it is 0 but within a tick (a call upstream that emitted several packets). A node that
  /// can do its work for several packets at once (pack them into one datagram, say) may hold
  /// back while this is above 0, and must finish when it is 0 or when its call fails.
  std::size_t queued() const { return queued_; }
  /// Sources only: overrides the tick's capture time (a camera's own timestamp, say).
  void set_capture_ns(std::int64_t ns) { header_.capture_ns = ns; }
  /// Sources only: overrides the tick's sequence number (a remote source's own, so that
  /// packets of two sources made from one frame still match downstream).
  void set_seq(std::uint64_t seq) { header_.seq = seq; }
  /// Sources only: there will be no more packets; the executor drains and closes the graph.
  void end_of_stream() { end_of_stream_ = true; }
  bool end_of_stream_requested() const { return end_of_stream_; }
  /// The id of the node in the graph file.
  const std::string& node_id() const { return node_id_; }
  /// The node's logger: its lines carry the node's id and type, at the node's level (see
  /// NodeLog). The same for every call, and for the sibling contexts of a reentrant node.
  /// @code
  /// ctx.log().warn("skipped '" + file.string() + "' (not a readable image)");
  /// @endcode
  const NodeLog& log() const { return *log_; }
  /// In Node::stop(): whether the run failed (a node threw, failed to start, ...) rather than
  /// ending or being stopped; a writer then discards what it wrote instead of committing it.
  bool run_failed() const { return run_failed_; }
  /// Publishes a named metric of the node (an evaluator's accuracy, a tracker's error): it
  /// lands in the run report under nodes.<id>.metrics, in the summary and in Prometheus.
  /// The last value set wins.
  void metric(std::string_view name, nlohmann::json value);

 private:
  friend struct detail::ContextAccess;
  struct InputSlot {
    std::string name;
    std::string_view type;  // interned: outlives every packet
    Packet packet;
    mutable const char* type_seen = nullptr;  // see same_type
  };
  struct OutputSlot {
    std::string name;
    std::string_view type;
    bool connected = false;
    mutable const char* type_seen = nullptr;
  };
  struct ScratchSlot {
    const void* key;
    std::size_t index;
    void* object;
    void (*destroy)(void*);
  };
  struct SiblingOf {};
  Context(const Context& primary, SiblingOf);

  // Port names are short and usually string literals, types are interned, and this runs on
  // every call of every node: compare eight, then four bytes at a time, not byte by byte nor
  // through a call to memcmp.
  static bool same(std::string_view a, std::string_view b) {
    std::size_t n = a.size();
    if (n != b.size()) return false;
    const char *p = a.data(), *q = b.data();
    if (p == q) return true;
    for (; n >= 8; n -= 8, p += 8, q += 8) {
      if (load<std::uint64_t>(p) != load<std::uint64_t>(q)) return false;
    }
    if (n >= 4) {  // the first and the last four, overlapping
      return load<std::uint32_t>(p) == load<std::uint32_t>(q) &&
             load<std::uint32_t>(p + n - 4) == load<std::uint32_t>(q + n - 4);
    }
    for (; n > 0; --n, ++p, ++q) {
      if (*p != *q) return false;
    }
    return true;
  }
  template <class U>
  static U load(const char* p) {
    U v;
    std::memcpy(&v, p, sizeof v);
    return v;
  }
  // Type names come from TypeTraits (static storage in a library that outlives the node) or
  // are interned, so a pointer once found equal in content stays so: after the first call a
  // node's type check is one pointer compare, not a string compare. Port names may be
  // temporaries and are always compared in full.
  static bool same_type(std::string_view slot, const char*& seen, std::string_view t) {
    if (t.data() == seen || t.data() == slot.data()) return t.size() == slot.size();
    if (!same(slot, t)) return false;
    seen = t.data();
    return true;
  }
  // By pointer, not by index: vector::size() divides by the slot's size.
  std::size_t find_input(std::string_view port) const {
    for (const InputSlot* s = inputs_.data(); s != inputs_.data() + inputs_.size(); ++s) {
      if (same(s->name, port)) return static_cast<std::size_t>(s - inputs_.data());
    }
    fail_port("input", port, {});
  }
  std::size_t find_output(std::string_view port) const {
    for (const OutputSlot* s = outputs_.data(); s != outputs_.data() + outputs_.size(); ++s) {
      if (same(s->name, port)) return static_cast<std::size_t>(s - outputs_.data());
    }
    fail_port("output", port, {});
  }
  std::size_t output_index(std::string_view port, std::string_view type) const {
    std::size_t i = find_output(port);
    const OutputSlot& o = outputs_[i];
    if (!same_type(o.type, o.type_seen, type)) fail_port("output", port, type);
    return i;
  }
  void emit_payload(std::size_t port, std::shared_ptr<const void> payload) {
    if (!payload) fail_empty(outputs_[port].name);
    emitted_.emplace_back(static_cast<std::uint32_t>(port),
                          Packet{header_, std::move(payload), outputs_[port].type});
  }
  detail::PortPool& pool(std::size_t port) { return *pools_[port]; }
  void add_scratch(const void* key, std::size_t index, void* object, void (*destroy)(void*));
  [[noreturn]] void fail_empty(std::string_view port) const;
  [[noreturn]] void fail_port(const char* what, std::string_view port, std::string_view type) const;

  std::string node_id_;
  PacketHeader header_;
  bool end_of_stream_ = false;
  std::uint32_t queued_ = 0;  // beside the flag, in its padding: the hot members stay put
  std::vector<InputSlot> inputs_;
  std::vector<OutputSlot> outputs_;
  std::vector<std::pair<std::uint32_t, Packet>> emitted_;
  // Beside outputs_, not in OutputSlot: a 64-byte slot keeps find_output's index a shift.
  std::vector<detail::PortPool*> pools_;
  std::shared_ptr<detail::NodeShared> shared_;  // pools and metrics, one per node
  std::shared_ptr<NodeLog> log_;                // the node's, shared with its Params
  std::vector<ScratchSlot> scratch_;
  bool run_failed_ = false;
};

}  // namespace kestrel
