#include "kestrel/context.hpp"

#include "kestrel/error.hpp"
#include "kestrel/spec.hpp"

#include <mutex>
#include <set>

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

std::size_t Context::find_input(std::string_view port) const {
  for (std::size_t i = 0; i < inputs_.size(); ++i) {
    if (inputs_[i].name == port) return i;
  }
  fail_port("input", port, {});
}

std::size_t Context::input_index(std::string_view port, std::string_view type) const {
  std::size_t i = find_input(port);
  if (inputs_[i].type != type) fail_port("input", port, type);
  return i;
}

std::size_t Context::output_index(std::string_view port, std::string_view type) const {
  for (std::size_t i = 0; i < outputs_.size(); ++i) {
    if (outputs_[i].name == port) {
      if (outputs_[i].type != type) fail_port("output", port, type);
      return i;
    }
  }
  fail_port("output", port, {});
}

const Packet& Context::packet(std::string_view port) const {
  return inputs_[find_input(port)].packet;
}

bool Context::has(std::string_view port) const {
  return static_cast<bool>(inputs_[find_input(port)].packet);
}

void Context::emit_payload(std::size_t port, std::shared_ptr<const void> payload) {
  if (!payload) {
    throw Error(ErrorCode::kNode,
                "node '" + node_id_ + "': emitted a null payload on '" + outputs_[port].name + "'");
  }
  emitted_.emplace_back(static_cast<std::uint32_t>(port),
                        Packet{header_, std::move(payload), outputs_[port].type});
}

void Context::forward(std::string_view in, std::string_view out) {
  std::size_t i = find_input(in);
  std::size_t o = output_index(out, inputs_[i].type);
  Packet& p = inputs_[i].packet;
  if (!p) {
    throw Error(ErrorCode::kNode, "node '" + node_id_ + "': forward from empty input '" +
                                      std::string(in) + "'");
  }
  p.type = outputs_[o].type;
  emitted_.emplace_back(static_cast<std::uint32_t>(o), std::move(p));
}

}  // namespace kestrel
