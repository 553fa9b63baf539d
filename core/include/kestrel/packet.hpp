// Packets: an immutable, shared payload plus the header set by the source.
#pragma once

#include <cstdint>
#include <memory>
#include <string_view>

#include "kestrel/api.hpp"

namespace kestrel {

/// Set by the source for every tick and carried unchanged through every node, so that the
/// end-to-end latency is known at every sink.
struct PacketHeader {
  std::uint64_t seq = 0;        ///< source sequence number, 0 for the first tick
  std::int64_t capture_ns = 0;  ///< capture time on the steady clock (kestrel::now_ns)
};

/// Names a payload type: edges are type-checked by this name at load time. Specialise it
/// with KESTREL_TYPE rather than by hand.
template <class T>
struct TypeTraits;

/// The registered name of payload type T.
template <class T>
constexpr std::string_view type_name() {
  return TypeTraits<T>::name;
}

/// Registers a payload type under a graph-wide name, at namespace scope:
/// @code
/// struct Blob { int area; };
/// KESTREL_TYPE(Blob, "my_plugin.blob");
/// @endcode
#define KESTREL_TYPE(Type, Name)                   \
  template <>                                      \
  struct kestrel::TypeTraits<Type> {               \
    static constexpr std::string_view name = Name; \
  }

/// The type name of an input that takes packets of every type (Spec::input_any).
inline constexpr std::string_view kAnyType = "any";

/// A process-lifetime copy of a type name, so packets may outlive the graph that made them.
KESTREL_API std::string_view intern_type_name(std::string_view name);

/// One payload in flight. Fan-out shares the pointer; nothing is copied unless a node
/// copies. `type` is the payload's registered name, in static storage: a TypeTraits name or
/// one returned by intern_type_name (Context compares such names by address once seen).
struct Packet {
  PacketHeader header;
  std::shared_ptr<const void> payload;
  std::string_view type;

  explicit operator bool() const noexcept { return payload != nullptr; }

  /// The payload as T, or null when the packet is empty or holds another type.
  template <class T>
  std::shared_ptr<const T> as() const {
    if (!payload || type != type_name<T>()) return nullptr;
    return std::static_pointer_cast<const T>(payload);
  }
};

}  // namespace kestrel
