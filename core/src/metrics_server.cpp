// The metrics endpoint: cpp-httplib parses and answers requests, Kestrel owns the sockets.
//
// Debian's cpp-httplib is a compiled library whose limits are fixed at its build: it reads a
// request line or a header line whole before checking its length (a 300 MB request line is
// 300 MB of memory) and keeps a pool thread per connection for its keep-alive timeout (300
// idle connections leave /metrics waiting minutes). So the server hands every accepted
// socket over (process_and_close_socket, its documented override point) to a poller that
// waits for a request without a thread, and a few workers that serve it through a stream of
// ours, which bounds the request line and head as it reads them (414 and 431 answered), the
// time a request may take to arrive, and the time a response may take to leave; httplib
// answers a body over the payload limit with 413.
#include "kestrel/metrics_server.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <httplib.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <unistd.h>

#include <condition_variable>
#include <cstring>
#include <deque>
#include <mutex>
#include <thread>
#include <vector>

#include "kestrel/clock.hpp"
#include "kestrel/error.hpp"
#include "kestrel/log.hpp"

namespace kestrel {

// A named namespace, not an anonymous one: MetricsServer::Impl and ControlServer::Impl,
// which have external linkage, hold a Listener.
namespace metrics_http {

constexpr std::size_t kMaxRequestLine = 8 * 1024;        // longer: 414
constexpr std::size_t kMaxHead = 16 * 1024;              // request line and headers; longer: 431
constexpr std::size_t kMaxPayload = 8 * 1024;            // a longer body: 413 (httplib's check)
constexpr std::int64_t kReadTimeoutNs = 5'000'000'000;   // a request, from its first byte
constexpr std::int64_t kWriteTimeoutNs = 5'000'000'000;  // a response
constexpr std::int64_t kIdleTimeoutNs = 5'000'000'000;   // a connection waiting for a request
constexpr std::size_t kWorkers = 4;                      // requests served at once
constexpr std::size_t kMaxConnections = 256;  // waiting for a request; beyond, the oldest closes
constexpr int kKeepAliveRequests = 100;       // requests on one connection

int remaining_ms(std::int64_t deadline_ns) {
  std::int64_t left = deadline_ns - now_ns();
  return left <= 0 ? 0 : int((left + 999'999) / 1'000'000);
}

// Waits until `fd` is ready for `events`, the deadline passes (false) or `stop_fd` is
// signalled (false).
bool wait_for(int fd, short events, int stop_fd, std::int64_t deadline_ns) {
  for (;;) {
    pollfd p[2] = {{fd, events, 0}, {stop_fd, POLLIN, 0}};
    int n = ::poll(p, 2, remaining_ms(deadline_ns));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0 || p[1].revents) return false;
    return p[0].revents != 0;
  }
}

void peer_or_self(int fd, bool peer, std::string& ip, int& port) {
  sockaddr_storage addr{};
  socklen_t len = sizeof addr;
  int r = peer ? ::getpeername(fd, reinterpret_cast<sockaddr*>(&addr), &len)
               : ::getsockname(fd, reinterpret_cast<sockaddr*>(&addr), &len);
  if (r != 0) return;
  char buf[INET6_ADDRSTRLEN] = {};
  if (addr.ss_family == AF_INET) {
    auto* a = reinterpret_cast<sockaddr_in*>(&addr);
    ::inet_ntop(AF_INET, &a->sin_addr, buf, sizeof buf);
    port = ntohs(a->sin_port);
  } else if (addr.ss_family == AF_INET6) {
    auto* a = reinterpret_cast<sockaddr_in6*>(&addr);
    ::inet_ntop(AF_INET6, &a->sin6_addr, buf, sizeof buf);
    port = ntohs(a->sin6_port);
  }
  ip = buf;
}

// One connection's bytes as httplib reads and writes them, with the limits above. httplib
// reads the request line and headers a byte at a time, so a limit checked here holds before
// its line buffer grows past it.
class BoundedStream final : public httplib::Stream {
 public:
  BoundedStream(int fd, int stop_fd) : fd_(fd), stop_fd_(stop_fd) {}

  /// Before each request: the head is counted afresh and the request's time starts.
  void begin_request() {
    head_bytes_ = 0;
    in_head_ = true;
    line_done_ = false;
    tail_ = 0;
    deadline_ns_ = now_ns() + kReadTimeoutNs;
  }
  bool buffered() const { return pos_ < len_; }
  /// An error answer was written here (414, 431): the connection closes after it.
  bool refused() const { return refused_; }

  bool is_readable() const override {
    return pos_ < len_ || wait_for(fd_, POLLIN, stop_fd_, deadline_ns_);
  }
  bool is_writable() const override {
    return !refused_ && wait_for(fd_, POLLOUT, stop_fd_, now_ns() + kWriteTimeoutNs);
  }

  ssize_t read(char* ptr, size_t size) override {
    if (refused_) return -1;
    if (pos_ == len_) {
      if (!wait_for(fd_, POLLIN, stop_fd_, deadline_ns_)) return -1;  // too slow, or stopping
      ssize_t n;
      do {
        n = ::recv(fd_, buf_, sizeof buf_, 0);
      } while (n < 0 && errno == EINTR);
      if (n <= 0) return n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK) ? -1 : n;
      pos_ = 0;
      len_ = std::size_t(n);
    }
    std::size_t n = std::min(size, len_ - pos_);
    for (std::size_t i = 0; i < n && in_head_; ++i) {
      char c = buf_[pos_ + i];
      if (++head_bytes_ > (line_done_ ? kMaxHead : kMaxRequestLine)) {
        refuse(line_done_ ? 431 : 414);
        return -1;
      }
      if (c == '\n') line_done_ = true;
      // The head ends at an empty line: "\r\n\r\n", or "\n\n" from a lax client.
      tail_ = (tail_ << 8) | std::uint8_t(c);
      if ((tail_ & 0xffffffff) == 0x0d0a0d0a || (tail_ & 0xffff) == 0x0a0a) in_head_ = false;
    }
    std::memcpy(ptr, buf_ + pos_, n);
    pos_ += n;
    return ssize_t(n);
  }

  ssize_t write(const char* ptr, size_t size) override {
    if (refused_) return -1;  // httplib's own answer after ours (a 400 for a failed read)
    return send_all(ptr, size);
  }
  void get_remote_ip_and_port(std::string& ip, int& port) const override {
    peer_or_self(fd_, true, ip, port);
  }
  void get_local_ip_and_port(std::string& ip, int& port) const override {
    peer_or_self(fd_, false, ip, port);
  }
  socket_t socket() const override { return fd_; }

 private:
  void refuse(int status) {
    std::string head = "HTTP/1.1 " + std::to_string(status) +
                       (status == 414 ? " URI Too Long" : " Request Header Fields Too Large") +
                       "\r\nContent-Length: 0\r\nConnection: close\r\n\r\n";
    send_all(head.data(), head.size());
    refused_ = true;
  }
  ssize_t send_all(const char* ptr, std::size_t size) {
    const std::int64_t deadline = now_ns() + kWriteTimeoutNs;
    std::size_t done = 0;
    while (done < size) {
      ssize_t n = ::send(fd_, ptr + done, size - done, MSG_NOSIGNAL);
      if (n > 0) {
        done += std::size_t(n);
      } else if (n < 0 && errno == EINTR) {
        continue;
      } else if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
        if (!wait_for(fd_, POLLOUT, stop_fd_, deadline)) return -1;
      } else {
        return -1;
      }
    }
    return ssize_t(done);
  }

  int fd_, stop_fd_;
  char buf_[4096];
  std::size_t pos_ = 0, len_ = 0;
  std::size_t head_bytes_ = 0;
  bool in_head_ = true, line_done_ = false, refused_ = false;
  std::uint32_t tail_ = 0;
  std::int64_t deadline_ns_ = 0;
};

// Closes after a response without resetting the connection: what the client still sends (the
// rest of an oversized request) is read and dropped for a moment, so that the answer already
// sent is not lost to a reset. Bounded in time and bytes.
void close_gracefully(int fd, int stop_fd) {
  ::shutdown(fd, SHUT_WR);
  char scratch[4096];
  const std::int64_t deadline = now_ns() + 1'000'000'000;
  for (std::size_t drained = 0; drained < (1u << 20);) {
    ssize_t n = ::recv(fd, scratch, sizeof scratch, MSG_DONTWAIT);
    if (n > 0) {
      drained += std::size_t(n);
      continue;
    }
    if (n == 0 || (errno != EAGAIN && errno != EWOULDBLOCK && errno != EINTR)) break;
    if (drained == 0) break;  // nothing was pending: nothing to lose to a reset
    if (!wait_for(fd, POLLIN, stop_fd, deadline)) break;
  }
  ::close(fd);
}

// Runs the accept loop's task at once, on the accept thread: process_and_close_socket below
// only hands the socket to the poller.
class InlineQueue final : public httplib::TaskQueue {
 public:
  void enqueue(std::function<void()> fn) override { fn(); }
  void shutdown() override {}
};

class BoundedServer final : public httplib::Server {
 public:
  BoundedServer() {
    new_task_queue = [] { return new InlineQueue(); };
    set_payload_max_length(kMaxPayload);
    stop_fd_ = ::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
    wake_fd_ = ::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
    if (stop_fd_ < 0 || wake_fd_ < 0) {
      close_fds();
      throw Error(ErrorCode::kIo, std::string("metrics server: eventfd: ") + std::strerror(errno));
    }
  }
  ~BoundedServer() override {
    halt();
    close_fds();
  }

  /// Starts the poller and the workers (before listening).
  void launch() {
    poller_ = std::thread([this] { poll_loop(); });
    for (std::size_t i = 0; i < kWorkers; ++i) workers_.emplace_back([this] { work_loop(); });
  }
  /// A backlog for many clients connecting at once (httplib's is 5).
  void widen_backlog() { ::listen(svr_sock_, SOMAXCONN); }
  /// Stops the poller and the workers and closes every connection; after stop().
  void halt() {
    if (stop_fd_ >= 0) {
      std::uint64_t one = 1;
      [[maybe_unused]] auto r = ::write(stop_fd_, &one, sizeof one);
    }
    {
      std::lock_guard lock(mu_);
      stopping_ = true;
    }
    cv_.notify_all();
    if (poller_.joinable()) poller_.join();
    for (auto& w : workers_) {
      if (w.joinable()) w.join();
    }
    workers_.clear();
    std::lock_guard lock(mu_);
    for (const Conn& c : incoming_) ::close(c.fd);
    for (const Conn& c : ready_) ::close(c.fd);
    incoming_.clear();
    ready_.clear();
  }

 private:
  struct Conn {
    int fd;
    std::int64_t deadline_ns;  // closed if no request has come by then
    int served;
  };

  bool process_and_close_socket(socket_t sock) override {
    int flags = ::fcntl(sock, F_GETFL);
    ::fcntl(sock, F_SETFL, flags | O_NONBLOCK);
    hand_to_poller({sock, now_ns() + kIdleTimeoutNs, 0});
    return true;
  }

  void hand_to_poller(Conn c) {
    {
      std::lock_guard lock(mu_);
      if (stopping_) {
        ::close(c.fd);
        return;
      }
      incoming_.push_back(c);
    }
    std::uint64_t one = 1;
    [[maybe_unused]] auto r = ::write(wake_fd_, &one, sizeof one);
  }

  // Waits for requests on every open connection, with no thread per connection; a readable
  // one goes to a worker, one idle past its deadline is closed, and beyond kMaxConnections the
  // longest waiting is closed to make room.
  void poll_loop() {
    std::vector<Conn> waiting;  // the poller's own
    std::vector<pollfd> fds;
    for (;;) {
      {
        std::lock_guard lock(mu_);
        if (stopping_) break;
        for (const Conn& c : incoming_) waiting.push_back(c);
        incoming_.clear();
      }
      if (waiting.size() > kMaxConnections) {
        std::size_t excess = waiting.size() - kMaxConnections;
        for (std::size_t i = 0; i < excess; ++i) ::close(waiting[i].fd);
        waiting.erase(waiting.begin(), waiting.begin() + std::ptrdiff_t(excess));
      }
      fds.assign({{stop_fd_, POLLIN, 0}, {wake_fd_, POLLIN, 0}});
      std::int64_t next = now_ns() + kIdleTimeoutNs;
      for (const Conn& c : waiting) {
        fds.push_back({c.fd, POLLIN, 0});
        next = std::min(next, c.deadline_ns);
      }
      int n = ::poll(fds.data(), fds.size(), remaining_ms(next));
      if (n < 0 && errno != EINTR) break;
      if (fds[0].revents) break;
      if (fds[1].revents) {
        std::uint64_t v;
        [[maybe_unused]] auto r = ::read(wake_fd_, &v, sizeof v);
      }
      const std::int64_t now = now_ns();
      std::vector<Conn> keep, ready;
      for (std::size_t i = 0; i < waiting.size(); ++i) {
        if (fds[i + 2].revents) {
          ready.push_back(waiting[i]);  // a request, or the peer closed: a worker finds out
        } else if (now >= waiting[i].deadline_ns) {
          ::close(waiting[i].fd);
        } else {
          keep.push_back(waiting[i]);
        }
      }
      waiting.swap(keep);
      if (!ready.empty()) {
        {
          std::lock_guard lock(mu_);
          for (const Conn& c : ready) ready_.push_back(c);
        }
        cv_.notify_all();
      }
    }
    for (const Conn& c : waiting) ::close(c.fd);
  }

  void work_loop() {
    for (;;) {
      Conn c;
      {
        std::unique_lock lock(mu_);
        cv_.wait(lock, [&] { return stopping_ || !ready_.empty(); });
        if (stopping_) return;
        c = ready_.front();
        ready_.pop_front();
      }
      serve(c);
    }
  }

  // Serves the requests that have come on `c` (pipelined ones back to back), then gives the
  // connection back to the poller or closes it.
  void serve(Conn c) {
    BoundedStream stream(c.fd, stop_fd_);
    for (;;) {
      stream.begin_request();
      bool last = ++c.served >= kKeepAliveRequests;
      bool closed = false;
      bool ok = process_request(stream, last, closed, nullptr);
      if (!ok || closed || last || stream.refused()) {
        close_gracefully(c.fd, stop_fd_);
        return;
      }
      if (!stream.buffered()) break;
    }
    c.deadline_ns = now_ns() + kIdleTimeoutNs;
    hand_to_poller(c);
  }

  void close_fds() {
    if (stop_fd_ >= 0) ::close(stop_fd_);
    if (wake_fd_ >= 0) ::close(wake_fd_);
    stop_fd_ = wake_fd_ = -1;
  }

  int stop_fd_ = -1, wake_fd_ = -1;
  std::mutex mu_;
  std::condition_variable cv_;
  bool stopping_ = false;
  std::vector<Conn> incoming_;  // to the poller: new, or back after a request
  std::deque<Conn> ready_;      // to a worker: readable
  std::thread poller_;
  std::vector<std::thread> workers_;
};

// One listening server and its accept thread: what MetricsServer and ControlServer share.
struct Listener {
  BoundedServer server;
  std::thread thread;
  std::string host;
  int port = 0;

  // Binds `address` ("HOST:PORT", or a bare port on loopback) for `what` ("--metrics").
  void bind(const std::string& address, const char* flag, const char* what) {
    auto colon = address.rfind(':');
    std::string h = colon == std::string::npos ? "127.0.0.1" : address.substr(0, colon);
    std::string port_text = colon == std::string::npos ? address : address.substr(colon + 1);
    int p = -1;
    try {
      std::size_t used = 0;
      p = std::stoi(port_text, &used);
      if (used != port_text.size()) p = -1;
    } catch (const std::exception&) {
    }
    if (p < 0 || p > 65535 || h.empty()) {
      throw Error(ErrorCode::kUsage,
                  std::string(flag) + " expects HOST:PORT or PORT, got '" + address + "'");
    }
    host = h;
    port = p == 0 ? server.bind_to_any_port(host) : (server.bind_to_port(host, p) ? p : -1);
    if (port <= 0) {
      throw Error(ErrorCode::kIo, "cannot listen on " + host + ":" + port_text + " for " + what);
    }
    server.widen_backlog();
    server.launch();
    thread = std::thread([this] { server.listen_after_bind(); });
  }
  ~Listener() {
    server.stop();
    if (thread.joinable()) thread.join();
    server.halt();
  }
};

void answer_json(httplib::Response& res, int status, const nlohmann::json& body) {
  res.status = status;
  res.set_content(body.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace) + "\n",
                  "application/json");
}

// Whether `s` is valid UTF-8 (what a JSON string may hold).
bool utf8(const std::string& s) {
  for (std::size_t i = 0; i < s.size();) {
    const auto c = static_cast<unsigned char>(s[i]);
    const std::size_t n = c < 0x80 ? 1 : (c >> 5) == 0x6 ? 2 : (c >> 4) == 0xe ? 3 : (c >> 3) == 0x1e ? 4 : 0;
    if (n == 0 || i + n > s.size()) return false;
    for (std::size_t k = 1; k < n; ++k) {
      if ((static_cast<unsigned char>(s[i + k]) >> 6) != 0x2) return false;
    }
    i += n;
  }
  return true;
}

// A browser sends Origin with a cross-site POST, and a "simple" one (text/plain) needs no
// preflight: a web page open on the vehicle's computer must not retune it. curl and scripts
// send none.
bool refused_origin(const httplib::Request& req, httplib::Response& res) {
  if (!req.has_header("Origin")) return false;
  answer_json(res, 403, {{"error", "requests from a web page (with an Origin header) are refused"}});
  return true;
}

// "/params/slice/high" -> {"slice", "high"}; percent-escapes are already decoded by httplib.
std::vector<std::string> path_parts(const std::string& path) {
  std::vector<std::string> parts;
  std::size_t at = 0;
  while (at < path.size()) {
    std::size_t next = path.find('/', at);
    if (next == std::string::npos) next = path.size();
    if (next > at) parts.push_back(path.substr(at, next - at));
    at = next + 1;
  }
  return parts;
}

}  // namespace metrics_http

using namespace metrics_http;  // this file's own helpers, below

struct MetricsServer::Impl {
  Listener listener;
};

MetricsServer::MetricsServer(const Pipeline& pipeline, const std::string& address)
    : impl_(std::make_unique<Impl>()) {
  impl_->listener.server.Get("/metrics",
                             [&pipeline](const httplib::Request&, httplib::Response& res) {
                               res.set_content(pipeline.prometheus(), "text/plain; version=0.0.4");
                             });
  impl_->listener.bind(address, "--metrics", "metrics");
}

MetricsServer::~MetricsServer() = default;

int MetricsServer::port() const { return impl_->listener.port; }
const std::string& MetricsServer::host() const { return impl_->listener.host; }

struct ControlServer::Impl {
  Listener listener;
};

ControlServer::ControlServer(Pipeline& pipeline, const std::string& address)
    : impl_(std::make_unique<Impl>()) {
  httplib::Server& s = impl_->listener.server;
  auto get = [&pipeline](const httplib::Request& req, httplib::Response& res) {
    const std::vector<std::string> parts = path_parts(req.path);  // "params", node, param
    nlohmann::json all = pipeline.live_params();
    if (parts.size() == 1) return answer_json(res, 200, all);
    if (!all.contains(parts[1])) {
      return answer_json(res, 404, {{"error", "no node '" + parts[1] + "' with live params"}});
    }
    if (parts.size() == 2) return answer_json(res, 200, all[parts[1]]);
    if (parts.size() == 3 && all[parts[1]].contains(parts[2]))
      return answer_json(res, 200, all[parts[1]][parts[2]]);
    answer_json(res, 404, {{"error", "no live param '" + req.path.substr(8) + "'"}});
  };
  s.Get("/params", get);
  s.Get(R"(/params/([^/]+))", get);
  s.Get(R"(/params/([^/]+)/([^/]+))", get);
  auto change = [&pipeline](const httplib::Request& req, httplib::Response& res) {
    if (refused_origin(req, res)) return;
    const std::string node = req.matches[1], param = req.matches[2];
    if (!utf8(node) || !utf8(param) || !utf8(req.body))
      return answer_json(res, 400, {{"error", "the path and the body must be UTF-8"}});
    // The body is the value as JSON (120, true, "bgr8"); text that is not JSON is a string,
    // as for --set.
    nlohmann::json value = nlohmann::json::parse(req.body, nullptr, false);
    if (value.is_discarded()) value = req.body;
    try {
      nlohmann::json done = pipeline.set_param(node, param, value);
      done["applies"] = "from the node's next call";
      answer_json(res, 200, done);
    } catch (const ParamRefused& e) {
      const int status = e.reason() == ParamRefused::kNotFound  ? 404
                         : e.reason() == ParamRefused::kNotLive ? 409
                                                                : 400;
      answer_json(res, status, {{"error", e.what()}});
    } catch (const std::exception& e) {
      answer_json(res, 500, {{"error", e.what()}});
    }
  };
  s.Post(R"(/params/([^/]+)/([^/]+))", change);
  s.Put(R"(/params/([^/]+)/([^/]+))", change);
  // A node's log level, as --log-level NODE=LEVEL sets it at load: the body is its name.
  s.Post(R"(/log/([^/]+))", [&pipeline](const httplib::Request& req, httplib::Response& res) {
    if (refused_origin(req, res)) return;
    if (!utf8(req.matches[1]) || !utf8(req.body))
      return answer_json(res, 400, {{"error", "the path and the body must be UTF-8"}});
    std::string name = req.body;
    if (name.size() >= 2 && name.front() == '"' && name.back() == '"')
      name = name.substr(1, name.size() - 2);
    std::optional<LogLevel> level = parse_log_level(name);
    if (!level) {
      std::string names;
      for (const auto& n : log_level_names()) names += (names.empty() ? "" : ", ") + n;
      return answer_json(res, 400, {{"error", "expected a log level (" + names + "), got '" +
                                                  req.body + "'"}});
    }
    try {
      pipeline.set_log_level(req.matches[1], *level);
      answer_json(res, 200, {{"node", std::string(req.matches[1])}, {"log_level", name}});
    } catch (const Error& e) {
      answer_json(res, 404, {{"error", e.what()}});
    }
  });
  impl_->listener.bind(address, "--control", "control");
}

ControlServer::~ControlServer() = default;

int ControlServer::port() const { return impl_->listener.port; }
const std::string& ControlServer::host() const { return impl_->listener.host; }

}  // namespace kestrel
