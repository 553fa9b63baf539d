#include "kestrel/context.hpp"

#include <mutex>
#include <set>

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

Context::Context(std::string node_id, const Spec& spec) : node_id_(std::move(node_id)) {
  for (const auto& p : spec.inputs()) inputs_.push_back({p.name, intern_type_name(p.type), {}});
  for (const auto& p : spec.outputs()) outputs_.push_back({p.name, intern_type_name(p.type)});
  emitted_.reserve(outputs_.size() * 2);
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
  std::lock_guard lock(metrics_mu_);
  metrics_.insert_or_assign(std::string(name), std::move(value));
}

void Context::fail_empty(std::string_view port) const {
  throw Error(ErrorCode::kNode, "node '" + node_id_ + "': nothing to emit or forward on '" +
                                    std::string(port) + "' (empty payload or unset input)");
}

}  // namespace kestrel
