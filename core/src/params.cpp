#include "kestrel/params.hpp"

namespace kestrel {

Params::Params() : log_(std::make_shared<NodeLog>("", "")) {}

Params::Params(std::string node_id, nlohmann::json values, std::shared_ptr<NodeLog> log)
    : node_id_(std::move(node_id)),
      values_(std::move(values)),
      log_(log ? std::move(log) : std::make_shared<NodeLog>(node_id_, "")) {}

const nlohmann::json& Params::at(std::string_view name) const {
  auto it = values_.find(name);
  if (it == values_.end()) {
    throw Error(ErrorCode::kParam,
                "node '" + node_id_ + "': no param '" + std::string(name) + "' is declared");
  }
  return *it;
}

bool Params::contains(std::string_view name) const { return values_.contains(name); }

}  // namespace kestrel
