// HTTP endpoints of a running pipeline: Prometheus metrics, and live params.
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

/// Serves the live params of `pipeline` until destroyed (`kestrel run --control`):
///   GET  /params                  every node's live params and their values, as JSON
///   GET  /params/NODE[/PARAM]     one node's, one param's
///   POST /params/NODE/PARAM       body: the new value as JSON (`120`, `true`, `"floor"`;
///                                 text that is not JSON is taken as a string)
///   POST /log/NODE                body: a log level name (`debug`): the node's log level
/// A change is checked as Pipeline::set_param checks it and answered 200 with
/// {"node", "param", "from", "to"}; else 404 (no such node or param), 409 (not live) or 400
/// (a bad value), with {"error": why}, and nothing changes.
/// @code
/// kestrel::ControlServer control(*pipeline, "8080");  // loopback only
/// // curl -X POST localhost:8080/params/slice/high -d 120
/// @endcode
/// The address is as MetricsServer's: a bare port binds to loopback only.
class KESTREL_API ControlServer {
 public:
  ControlServer(Pipeline& pipeline, const std::string& address);
  ~ControlServer();
  ControlServer(const ControlServer&) = delete;
  ControlServer& operator=(const ControlServer&) = delete;
  int port() const;
  const std::string& host() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace kestrel
