// The validated params a node is configured with.
#pragma once

#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

#include "kestrel/api.hpp"
#include "kestrel/error.hpp"
#include "kestrel/log.hpp"

namespace kestrel {

/// Every declared param of one node, already type- and range-checked, defaults filled in and
/// path params resolved against the graph file's folder.
class KESTREL_API Params {
 public:
  Params();
  /// `log` is the node's logger (the one its Context will have); null: a new one for
  /// `node_id`, of no type, at the runner's level.
  Params(std::string node_id, nlohmann::json values, std::shared_ptr<NodeLog> log = nullptr);

  /// The value of `name` as T. Throws Error(kParam) naming the node when `name` is undeclared.
  template <class T>
  T get(std::string_view name) const {
    const nlohmann::json& v = at(name);
    try {
      if constexpr (std::is_same_v<T, std::filesystem::path>) {
        return std::filesystem::path(v.get<std::string>());
      } else {
        return v.get<T>();
      }
    } catch (const nlohmann::json::exception& e) {
      throw Error(ErrorCode::kParam, "node '" + node_id_ + "': param '" + std::string(name) +
                                         "' cannot be read as the requested type: " + e.what());
    }
  }

  const nlohmann::json& at(std::string_view name) const;
  bool contains(std::string_view name) const;
  const nlohmann::json& json() const { return values_; }
  const std::string& node_id() const { return node_id_; }
  /// The node's logger, for configure (see NodeLog):
  /// @code
  /// p.log().info("loaded " + std::to_string(n) + " prototypes from " + file.string());
  /// @endcode
  const NodeLog& log() const { return *log_; }

 private:
  std::string node_id_;
  nlohmann::json values_ = nlohmann::json::object();
  std::shared_ptr<NodeLog> log_;
};

}  // namespace kestrel
