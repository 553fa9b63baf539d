#include "kestrel/testing.hpp"

#include <map>

#include "context_access.hpp"
#include "kestrel/clock.hpp"
#include "kestrel/error.hpp"
#include "kestrel/graph.hpp"
#include "kestrel/params.hpp"

namespace kestrel::testing {

struct Harness::Impl {
  std::unique_ptr<Registry> registry;
  const NodeType* type = nullptr;
  std::shared_ptr<Node> node;
  std::unique_ptr<Context> ctx;
  std::map<std::string, std::vector<Packet>> emitted;
  std::size_t queued = 0;  // the next call's Context::queued()
  PacketHeader next{};
  bool started = false;
};

Harness::Harness(const std::string& type, const nlohmann::json& params,
                 const std::vector<std::string>& plugin_dirs)
    : impl_(std::make_unique<Impl>()) {
  impl_->registry = std::make_unique<Registry>();
  impl_->registry->load(Registry::search_dirs(plugin_dirs));
  impl_->type = impl_->registry->find(type);
  if (!impl_->type) {
    std::vector<std::string> names;
    for (const auto* t : impl_->registry->types()) names.push_back(t->name);
    std::string near = nearest(type, names);
    throw Error(ErrorCode::kGraph, "harness: unknown node type '" + type + "'" +
                                       (near.empty() ? "" : " (did you mean '" + near + "'?)"));
  }
  // `{}` in a call is JSON null, not an empty object: both mean "no params".
  nlohmann::json resolved =
      resolve_params(impl_->type->spec, params.is_null() ? nlohmann::json::object() : params, type,
                     std::filesystem::current_path());
  impl_->node = impl_->registry->create(*impl_->type);
  // Named after its type, as the harness names the node in its messages.
  auto log = std::make_shared<NodeLog>(type, type);
  impl_->ctx = std::make_unique<Context>(type, impl_->type->spec, log);
  for (std::size_t o = 0; o < impl_->type->spec.outputs().size(); ++o) {
    detail::ContextAccess::set_connected(*impl_->ctx, o, true);
  }
  impl_->node->configure(Params(type, resolved, log));
}

Harness::~Harness() {
  try {
    stop();
  } catch (...) {  // a destructor does not throw; call stop() to see its errors
  }
}

void Harness::stage(const std::string& port, std::shared_ptr<const void> payload,
                    std::string_view type) {
  const auto& inputs = impl_->type->spec.inputs();
  for (std::size_t i = 0; i < inputs.size(); ++i) {
    if (inputs[i].name != port) continue;
    bool any = inputs[i].type == kAnyType;
    if (inputs[i].type != type && !any) {
      throw Error(ErrorCode::kUsage, "harness: input '" + port + "' takes '" + inputs[i].type +
                                         "', not '" + std::string(type) + "'");
    }
    detail::ContextAccess::input(*impl_->ctx, i) =
        Packet{impl_->next, std::move(payload), intern_type_name(any ? type : inputs[i].type)};
    return;
  }
  throw Error(ErrorCode::kUsage,
              "harness: node type '" + impl_->type->name + "' has no input '" + port + "'");
}

void Harness::set_header(PacketHeader h) { impl_->next = h; }

void Harness::set_queued(std::size_t n) { impl_->queued = n; }

void Harness::process() {
  Impl& im = *impl_;
  if (!im.started) {
    detail::NodeAccess::bind(*im.node, *im.ctx);  // as the executor does: from start on
    im.node->start();
    im.started = true;
  }
  if (im.next.capture_ns == 0) im.next.capture_ns = now_ns();
  detail::ContextAccess::begin(*im.ctx, im.next, im.queued);
  im.queued = 0;
  try {
    im.node->process(*im.ctx);
  } catch (...) {
    detail::ContextAccess::emitted(*im.ctx).clear();
    detail::ContextAccess::clear_inputs(*im.ctx);
    ++im.next.seq;
    im.next.capture_ns = 0;
    throw;
  }
  for (auto& [port, packet] : detail::ContextAccess::emitted(*im.ctx)) {
    im.emitted[im.type->spec.outputs()[port].name].push_back(std::move(packet));
  }
  detail::ContextAccess::emitted(*im.ctx).clear();
  detail::ContextAccess::clear_inputs(*im.ctx);
  ++im.next.seq;
  im.next.capture_ns = 0;
}

void Harness::unwire(const std::string& port) {
  const auto& outputs = impl_->type->spec.outputs();
  for (std::size_t o = 0; o < outputs.size(); ++o) {
    if (outputs[o].name != port) continue;
    if (impl_->started) throw Error(ErrorCode::kUsage, "harness: unwire before process()");
    detail::ContextAccess::set_connected(*impl_->ctx, o, false);
    return;
  }
  throw Error(ErrorCode::kUsage,
              "harness: node type '" + impl_->type->name + "' has no output '" + port + "'");
}

void Harness::stop(bool run_failed) {
  if (!impl_->started) return;
  impl_->started = false;
  detail::ContextAccess::set_run_failed(*impl_->ctx, run_failed);
  impl_->node->stop();
}

std::vector<Packet> Harness::packets(const std::string& port) const {
  if (!impl_->type->spec.find_output(port)) {
    throw Error(ErrorCode::kUsage,
                "harness: node type '" + impl_->type->name + "' has no output '" + port + "'");
  }
  auto it = impl_->emitted.find(port);
  return it == impl_->emitted.end() ? std::vector<Packet>{} : it->second;
}

bool Harness::ended() const { return impl_->ctx->end_of_stream_requested(); }

nlohmann::json Harness::metrics() const {
  nlohmann::json m = nlohmann::json::object();
  for (const auto& [k, v] : detail::ContextAccess::metrics(*impl_->ctx)) m[k] = v;
  return m;
}

Node& Harness::node() { return *impl_->node; }

}  // namespace kestrel::testing
