#include "kestrel/params.hpp"

namespace kestrel {

Params::Params(std::string node_id, nlohmann::json values)
    : node_id_(std::move(node_id)), values_(std::move(values)) {}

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
