#include "kestrel/context.hpp"

#include <mutex>
#include <set>

#include "context_access.hpp"
#include "kestrel/error.hpp"
#include "kestrel/graph.hpp"
#include "kestrel/spec.hpp"

namespace kestrel {

std::string_view intern_type_name(std::string_view name) {
  static std::mutex mu;
  static auto* names = new std::set<std::string, std::less<>>();  // never freed: see header
  std::lock_guard lock(mu);
  auto it = names->find(name);
  if (it == names->end()) it = names->emplace(name).first;
  return *it;
}

namespace detail {

NodeShared::NodeShared(std::size_t outputs) {
  pools.reserve(outputs);
  try {
    for (std::size_t i = 0; i < outputs; ++i) pools.push_back(new PortPool());
  } catch (...) {
    for (PortPool* p : pools) p->close();
    throw;
  }
}

NodeShared::~NodeShared() {
  for (PortPool* p : pools) p->close();
}

}  // namespace detail

Context::Context(std::string node_id, const Spec& spec, std::shared_ptr<NodeLog> log)
    : node_id_(std::move(node_id)),
      log_(log ? std::move(log) : std::make_shared<NodeLog>(node_id_, "")) {
  for (const auto& p : spec.inputs()) inputs_.push_back({p.name, intern_type_name(p.type), {}});
  for (const auto& p : spec.outputs()) outputs_.push_back({p.name, intern_type_name(p.type)});
  emitted_.reserve(outputs_.size() * 2);
  shared_ = std::make_shared<detail::NodeShared>(outputs_.size());
  pools_ = shared_->pools;
}

Context::Context(const Context& primary, SiblingOf)
    : node_id_(primary.node_id_),
      outputs_(primary.outputs_),
      pools_(primary.pools_),
      shared_(primary.shared_),
      log_(primary.log_),
      run_failed_(primary.run_failed_) {
  inputs_.reserve(primary.inputs_.size());
  for (const auto& s : primary.inputs_) inputs_.push_back({s.name, s.type, {}});
  emitted_.reserve(outputs_.size() * 2);
}

Context::~Context() {
  for (const ScratchSlot& s : scratch_) s.destroy(s.object);
}

void Context::add_scratch(const void* key, std::size_t index, void* object,
                          void (*destroy)(void*)) {
  scratch_.push_back({key, index, object, destroy});
}

// The cold path of every port lookup: only here are names listed and compared loosely.
void Context::fail_port(const char* what, std::string_view port, std::string_view type) const {
  std::string msg = "node '" + node_id_ + "': ";
  if (type.empty()) {
    const bool input = std::string_view(what) == "input";
    std::vector<std::string> names;
    if (input) {
      for (const auto& s : inputs_) names.push_back(s.name);
    } else {
      for (const auto& s : outputs_) names.push_back(s.name);
    }
    msg += std::string("no ") + what + " port '" + std::string(port) + "'";
    if (std::string near = nearest(std::string(port), names); !near.empty())
      msg += " (did you mean '" + near + "'?)";
    msg += std::string("; ") + what + "s: ";
    for (std::size_t i = 0; i < names.size(); ++i) msg += (i ? ", " : "") + names[i];
    if (names.empty()) msg += "none";
  } else {
    msg += std::string(what) + " port '" + std::string(port) + "' carries another type than '" +
           std::string(type) + "'";
  }
  throw Error(ErrorCode::kNode, msg);
}

const Packet& Context::packet(std::string_view port) const {
  return inputs_[find_input(port)].packet;
}

bool Context::has(std::string_view port) const {
  return static_cast<bool>(inputs_[find_input(port)].packet);
}

void Context::metric(std::string_view name, nlohmann::json value) {
  std::lock_guard lock(shared_->metrics_mu);
  // Found by the view first: a metric set every call makes no key string after the first.
  auto it = shared_->metrics.find(name);
  if (it != shared_->metrics.end())
    it->second = std::move(value);
  else
    shared_->metrics.emplace(std::string(name), std::move(value));
}

void Context::fail_empty(std::string_view port) const {
  throw Error(ErrorCode::kNode, "node '" + node_id_ + "': nothing to emit or forward on '" +
                                    std::string(port) + "' (empty payload or unset input)");
}

}  // namespace kestrel
