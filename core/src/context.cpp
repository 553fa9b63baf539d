#include "kestrel/context.hpp"

#include <mutex>
#include <set>

#include "kestrel/error.hpp"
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

Context::Context(std::string node_id, const Spec& spec) : node_id_(std::move(node_id)) {
  for (const auto& p : spec.inputs()) inputs_.push_back({p.name, intern_type_name(p.type), {}});
  for (const auto& p : spec.outputs()) outputs_.push_back({p.name, intern_type_name(p.type)});
  emitted_.reserve(outputs_.size() * 2);
}

void Context::fail_port(const char* what, std::string_view port, std::string_view type) const {
  std::string msg = "node '" + node_id_ + "': ";
  if (type.empty()) {
    msg += std::string("no ") + what + " port '" + std::string(port) + "'";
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
  std::lock_guard lock(metrics_mu_);
  metrics_.insert_or_assign(std::string(name), std::move(value));
}

void Context::fail_empty(std::string_view port) const {
  throw Error(ErrorCode::kNode, "node '" + node_id_ + "': nothing to emit or forward on '" +
                                    std::string(port) + "' (empty payload or unset input)");
}

}  // namespace kestrel
