// Executor-side access to a Context: fill inputs, collect what a node emitted.
#pragma once

#include <algorithm>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <vector>

#include "kestrel/context.hpp"
#include "kestrel/node.hpp"

namespace kestrel::detail {

/// What a node's contexts (the primary and its siblings) share: one pool per output port and
/// the metrics store. The last context to go closes the pools; objects still out then are
/// freed when they come back.
struct NodeShared {
  explicit NodeShared(std::size_t outputs);
  ~NodeShared();
  NodeShared(const NodeShared&) = delete;
  NodeShared& operator=(const NodeShared&) = delete;

  std::vector<PortPool*> pools;
  std::mutex metrics_mu;
  std::map<std::string, nlohmann::json, std::less<>> metrics;
};

struct ContextAccess {
  static const std::shared_ptr<NodeLog>& log(const Context& c) { return c.log_; }
  static Packet& input(Context& c, std::size_t i) { return c.inputs_[i].packet; }
  static std::vector<std::pair<std::uint32_t, Packet>>& emitted(Context& c) { return c.emitted_; }
  static void begin(Context& c, const PacketHeader& h, std::size_t queued = 0) {
    c.header_ = h;
    c.queued_ = static_cast<std::uint32_t>(std::min<std::size_t>(queued, UINT32_MAX));
  }
  static const std::string& input_name(const Context& c, std::size_t i) {
    return c.inputs_[i].name;
  }
  static void set_connected(Context& c, std::size_t output, bool on) {
    c.outputs_[output].connected = on;
  }
  static void set_run_failed(Context& c, bool failed) { c.run_failed_ = failed; }
  /// The node's metrics, set through any of its contexts.
  static std::map<std::string, nlohmann::json> metrics(const Context& c) {
    std::lock_guard lock(c.shared_->metrics_mu);
    return {c.shared_->metrics.begin(), c.shared_->metrics.end()};
  }
  /// A new context for the node of `primary`, for a call that overlaps another (reentrant
  /// nodes under the pool executor): the same id, ports and connected flags as `primary` has
  /// now, sharing its output pools and metrics, with its own inputs, header, emitted list and
  /// scratch. Set connected flags on the primary before making siblings.
  static std::unique_ptr<Context> make_sibling(const Context& primary) {
    return std::unique_ptr<Context>(new Context(primary, Context::SiblingOf{}));
  }
  /// The pool of output `output` (tests).
  static const PortPool& pool(const Context& c, std::size_t output) { return *c.pools_[output]; }
  // A slot whose payload was forwarded is empty already.
  static void clear_inputs(Context& c) {
    for (auto& s : c.inputs_) {
      if (s.packet.payload) s.packet = Packet{};
    }
  }
};

/// Counts the allocations made on the constructing thread while it lives, as memory
/// accounting debits them to a node (tests: steady-state allocation checks). Not nestable
/// inside a node's own tag; counts nothing where a sanitizer owns the heap (active() false).
class KESTREL_API AllocationCount {
 public:
  AllocationCount();
  ~AllocationCount();
  AllocationCount(const AllocationCount&) = delete;
  AllocationCount& operator=(const AllocationCount&) = delete;
  /// Allocations so far.
  std::uint64_t count() const;
  /// Whether allocations are counted in this build.
  static bool active();

 private:
  std::uint32_t tag_, prev_;
};

/// Gives a node its Context (Node::context()) before start.
struct NodeAccess {
  static void bind(Node& n, Context& c) { n.context_ = &c; }
};

}  // namespace kestrel::detail
