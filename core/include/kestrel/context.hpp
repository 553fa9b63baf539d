// What a node sees during one process() call.
#pragma once

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <type_traits>
#include <utility>
#include <vector>

#include "kestrel/api.hpp"
#include "kestrel/packet.hpp"

namespace kestrel {

namespace detail {
struct ContextAccess;
}

/// The inputs of the current input set, the outputs a node emits, and the header of the
/// current packet. Made by the executor, one per node, reused for every call.
///
/// Ports are named as in the node's Spec; a name that is not declared, or a payload type
/// other than the port's, throws Error naming the node and the port.
class KESTREL_API Context {
 public:
  Context(std::string node_id, const class Spec& spec);

  /// The payload on input `port` in this set, or null when the port is unwired or (for a
  /// `sync: latest` or back-edge input) nothing has arrived yet.
  template <class T>
  std::shared_ptr<const T> input(std::string_view port) const {
    const Packet& p = inputs_[input_index(port, type_name<T>())].packet;
    return p ? std::static_pointer_cast<const T>(p.payload) : nullptr;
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
  /// Emits a new payload on output `port`; it is moved into a shared packet.
  template <class T, class = std::enable_if_t<!std::is_pointer_v<std::decay_t<T>>>>
  void emit(std::string_view port, T&& value) {
    using V = std::decay_t<T>;
    emit(port, std::shared_ptr<const V>(std::make_shared<V>(std::forward<T>(value))));
  }
  /// Passes the packet on input `in` to output `out` unchanged (no copy, header kept).
  void forward(std::string_view in, std::string_view out);

  /// Header of the packet being processed: for a source, the tick's; otherwise the input set's.
  const PacketHeader& header() const { return header_; }
  /// Sources only: overrides the tick's capture time (a camera's own timestamp, say).
  void set_capture_ns(std::int64_t ns) { header_.capture_ns = ns; }
  /// Sources only: there will be no more packets; the executor drains and closes the graph.
  void end_of_stream() { end_of_stream_ = true; }
  bool end_of_stream_requested() const { return end_of_stream_; }
  /// The id of the node in the graph file.
  const std::string& node_id() const { return node_id_; }

 private:
  friend struct detail::ContextAccess;
  struct InputSlot {
    std::string name;
    std::string_view type;  // interned: outlives every packet
    Packet packet;
  };
  struct OutputSlot {
    std::string name;
    std::string_view type;
  };

  std::size_t input_index(std::string_view port, std::string_view type) const;
  std::size_t output_index(std::string_view port, std::string_view type) const;
  std::size_t find_input(std::string_view port) const;
  void emit_payload(std::size_t port, std::shared_ptr<const void> payload);
  [[noreturn]] void fail_port(const char* what, std::string_view port,
                              std::string_view type) const;

  std::string node_id_;
  PacketHeader header_;
  bool end_of_stream_ = false;
  std::vector<InputSlot> inputs_;
  std::vector<OutputSlot> outputs_;
  std::vector<std::pair<std::uint32_t, Packet>> emitted_;
};

}  // namespace kestrel
