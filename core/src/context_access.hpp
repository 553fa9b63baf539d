// Executor-side access to a Context: fill inputs, collect what a node emitted.
#pragma once

#include <map>

#include "kestrel/context.hpp"
#include "kestrel/node.hpp"

namespace kestrel::detail {

struct ContextAccess {
  static Packet& input(Context& c, std::size_t i) { return c.inputs_[i].packet; }
  static std::vector<std::pair<std::uint32_t, Packet>>& emitted(Context& c) { return c.emitted_; }
  static void begin(Context& c, const PacketHeader& h) { c.header_ = h; }
  static const std::string& input_name(const Context& c, std::size_t i) {
    return c.inputs_[i].name;
  }
  static void set_connected(Context& c, std::size_t output, bool on) {
    c.outputs_[output].connected = on;
  }
  static void set_run_failed(Context& c, bool failed) { c.run_failed_ = failed; }
  static std::map<std::string, nlohmann::json> metrics(const Context& c) {
    std::lock_guard lock(c.metrics_mu_);
    return {c.metrics_.begin(), c.metrics_.end()};
  }
  // A slot whose payload was forwarded is empty already.
  static void clear_inputs(Context& c) {
    for (auto& s : c.inputs_) {
      if (s.packet.payload) s.packet = Packet{};
    }
  }
};

/// Gives a node its Context (Node::context()) before start.
struct NodeAccess {
  static void bind(Node& n, Context& c) { n.context_ = &c; }
};

}  // namespace kestrel::detail
