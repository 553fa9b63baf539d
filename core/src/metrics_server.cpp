#include "kestrel/metrics_server.hpp"

#include <httplib.h>

#include <thread>

#include "kestrel/error.hpp"

namespace kestrel {

struct MetricsServer::Impl {
  httplib::Server server;
  std::thread thread;
  std::string host;
  int port = 0;
};

MetricsServer::MetricsServer(const Pipeline& pipeline, const std::string& address)
    : impl_(std::make_unique<Impl>()) {
  auto colon = address.rfind(':');
  std::string host = colon == std::string::npos ? "127.0.0.1" : address.substr(0, colon);
  std::string port = colon == std::string::npos ? address : address.substr(colon + 1);
  int p = -1;
  try {
    std::size_t used = 0;
    p = std::stoi(port, &used);
    if (used != port.size()) p = -1;
  } catch (const std::exception&) {
  }
  if (p < 0 || p > 65535 || host.empty()) {
    throw Error(ErrorCode::kUsage, "--metrics expects HOST:PORT or PORT, got '" + address + "'");
  }
  impl_->host = host;
  impl_->server.Get("/metrics", [&pipeline](const httplib::Request&, httplib::Response& res) {
    res.set_content(pipeline.prometheus(), "text/plain; version=0.0.4");
  });
  impl_->port = p == 0 ? impl_->server.bind_to_any_port(host)
                       : (impl_->server.bind_to_port(host, p) ? p : -1);
  if (impl_->port <= 0) {
    throw Error(ErrorCode::kIo, "cannot listen on " + host + ":" + port + " for metrics");
  }
  impl_->thread = std::thread([this] { impl_->server.listen_after_bind(); });
}

MetricsServer::~MetricsServer() {
  impl_->server.stop();
  if (impl_->thread.joinable()) impl_->thread.join();
}

int MetricsServer::port() const { return impl_->port; }
const std::string& MetricsServer::host() const { return impl_->host; }

}  // namespace kestrel
