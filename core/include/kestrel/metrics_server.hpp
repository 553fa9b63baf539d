// Prometheus text exposition of a running pipeline over HTTP.
#pragma once

#include <memory>
#include <string>

#include "kestrel/api.hpp"
#include "kestrel/pipeline.hpp"

namespace kestrel {

/// Serves GET /metrics (Prometheus text format 0.0.4) for `pipeline` until destroyed.
///
/// @code
/// kestrel::MetricsServer server(*pipeline, "127.0.0.1:9464");  // port 0: any free port
/// pipeline->run();
/// @endcode
/// The address is "HOST:PORT"; a bare port binds to loopback only, so a vehicle does not
/// expose its metrics to the network unless asked to.
class KESTREL_API MetricsServer {
 public:
  MetricsServer(const Pipeline& pipeline, const std::string& address);
  ~MetricsServer();
  MetricsServer(const MetricsServer&) = delete;
  MetricsServer& operator=(const MetricsServer&) = delete;
  /// The port actually bound (useful with port 0).
  int port() const;
  const std::string& host() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace kestrel
