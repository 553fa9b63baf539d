#include "kestrel/link/endpoint.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <kestrel/error.hpp>

namespace kestrel::link {

namespace {

kestrel::Error os_error(const std::string& what) {
  const int e = errno;  // before the string building below, which may allocate
  return kestrel::Error(kestrel::ErrorCode::kIo, what + ": " + std::strerror(e));
}

kestrel::Error bad_spec(const std::string& what) {
  return kestrel::Error(kestrel::ErrorCode::kParam, what);
}

int parse_int(const std::string& text, const std::string& spec, const char* what, int lo, int hi) {
  try {
    std::size_t used = 0;
    int v = std::stoi(text, &used);
    if (used == text.size() && v >= lo && v <= hi) return v;
  } catch (const std::exception&) {
  }
  throw bad_spec("endpoint '" + spec + "': " + what + " '" + text + "' is not a number from " +
                 std::to_string(lo) + " to " + std::to_string(hi));
}

speed_t baud_constant(int baud, const std::string& spec) {
  switch (baud) {
    case 9600:
      return B9600;
    case 19200:
      return B19200;
    case 38400:
      return B38400;
    case 57600:
      return B57600;
    case 115200:
      return B115200;
    case 230400:
      return B230400;
    case 460800:
      return B460800;
    case 921600:
      return B921600;
    default:
      throw bad_spec("endpoint '" + spec + "': baud " + std::to_string(baud) +
                     " is not one of 9600, 19200, 38400, 57600, 115200, 230400, "
                     "460800, 921600");
  }
}

constexpr const char* kForms = "udp:HOST:PORT, udpin:PORT or serial:PATH[:BAUD]";

}  // namespace

Endpoint::Endpoint(const std::string& spec) : spec_(spec) {
  const auto colon = spec.find(':');
  const std::string kind = spec.substr(0, colon);
  const std::string rest = colon == std::string::npos ? "" : spec.substr(colon + 1);
  if (kind == "udp" || kind == "udpin") {
    udp_ = true;
    listen_ = kind == "udpin";
    std::string host = "0.0.0.0", port_text = rest;
    if (!listen_) {
      const auto c = rest.rfind(':');
      if (c == std::string::npos || c == 0)
        throw bad_spec("endpoint '" + spec + "': expected udp:HOST:PORT");
      host = rest.substr(0, c);
      port_text = rest.substr(c + 1);
    }
    const int port = parse_int(port_text, spec, "port", listen_ ? 0 : 1, 65535);
    fd_ = ::socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (fd_ < 0) throw os_error("endpoint '" + spec + "': socket");
    if (listen_) {
      sockaddr_in a{};
      a.sin_family = AF_INET;
      a.sin_addr.s_addr = htonl(INADDR_ANY);
      a.sin_port = htons(static_cast<std::uint16_t>(port));
      if (::bind(fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0) {
        auto e = os_error("endpoint '" + spec + "': bind to port " + port_text);
        ::close(fd_);
        throw e;
      }
      return;
    }
    addrinfo hints{}, *found = nullptr;
    hints.ai_family = AF_INET;
    hints.ai_socktype = SOCK_DGRAM;
    if (int rc = ::getaddrinfo(host.c_str(), port_text.c_str(), &hints, &found); rc != 0) {
      ::close(fd_);
      throw kestrel::Error(kestrel::ErrorCode::kIo, "endpoint '" + spec + "': cannot resolve '" +
                                                        host + "': " + ::gai_strerror(rc));
    }
    std::memcpy(peer_, found->ai_addr, found->ai_addrlen);
    peer_len_ = static_cast<unsigned>(found->ai_addrlen);
    have_peer_ = true;
    ::freeaddrinfo(found);
    return;
  }
  if (kind == "serial") {
    std::string path = rest;
    int baud = 57600;
    if (const auto c = rest.rfind(':'); c != std::string::npos) {
      path = rest.substr(0, c);
      baud = parse_int(rest.substr(c + 1), spec, "baud", 1, 4000000);
    }
    if (path.empty()) throw bad_spec("endpoint '" + spec + "': no device path");
    const speed_t speed = baud_constant(baud, spec);
    // Non-blocking while it is set up: an open that waits for carrier would hang the start.
    fd_ = ::open(path.c_str(), O_RDWR | O_NOCTTY | O_CLOEXEC | O_NONBLOCK);
    if (fd_ < 0) throw os_error("endpoint '" + spec + "': cannot open " + path);
    termios t{};
    if (::tcgetattr(fd_, &t) != 0) {
      auto e = os_error("endpoint '" + spec + "': " + path + " is not a terminal");
      ::close(fd_);
      throw e;
    }
    // Raw 8N1 with no flow control: a tty left with RTS/CTS on and CTS unwired would block
    // every write.
    ::cfmakeraw(&t);
    ::cfsetispeed(&t, speed);
    ::cfsetospeed(&t, speed);
    t.c_cflag &= ~tcflag_t(CRTSCTS | CSTOPB);
    t.c_cflag |= CLOCAL | CREAD;
    if (::tcsetattr(fd_, TCSANOW, &t) != 0 ||
        ::fcntl(fd_, F_SETFL, ::fcntl(fd_, F_GETFL) & ~O_NONBLOCK) != 0) {
      auto e = os_error("endpoint '" + spec + "': cannot set " + path + " to raw " +
                        std::to_string(baud) + " baud");
      ::close(fd_);
      throw e;
    }
    ::tcflush(fd_, TCIOFLUSH);  // what the line held before
    return;
  }
  throw bad_spec("endpoint '" + spec + "': expected " + kForms);
}

Endpoint::~Endpoint() {
  if (fd_ >= 0) ::close(fd_);
}

bool Endpoint::send(std::span<const std::uint8_t> bytes) {
  if (udp_) {
    if (!have_peer_) return false;
    ssize_t n = ::sendto(fd_, bytes.data(), bytes.size(), 0,
                         reinterpret_cast<const sockaddr*>(peer_), peer_len_);
    // Nobody listening yet on a loopback port answers with ICMP: the next send may report it.
    if (n < 0 && errno != ECONNREFUSED) throw os_error("endpoint '" + spec_ + "': send");
    return n == static_cast<ssize_t>(bytes.size());
  }
  std::size_t done = 0;
  while (done < bytes.size()) {
    ssize_t n = ::write(fd_, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) throw os_error("endpoint '" + spec_ + "': write");
    done += static_cast<std::size_t>(n);
  }
  return true;
}

std::size_t Endpoint::receive(std::span<std::uint8_t> buf, std::chrono::milliseconds timeout) {
  pollfd p{fd_, POLLIN, 0};
  int rc = ::poll(&p, 1, static_cast<int>(timeout.count()));
  if (rc < 0 && errno == EINTR) return 0;
  if (rc < 0) throw os_error("endpoint '" + spec_ + "': poll");
  if (rc == 0) return 0;
  if (udp_) {
    sockaddr_storage from{};
    socklen_t len = sizeof from;
    ssize_t n =
        ::recvfrom(fd_, buf.data(), buf.size(), 0, reinterpret_cast<sockaddr*>(&from), &len);
    if (n < 0 && (errno == ECONNREFUSED || errno == EINTR)) return 0;
    if (n < 0) throw os_error("endpoint '" + spec_ + "': receive");
    if (listen_ && len <= sizeof peer_) {  // answer whoever spoke last
      std::memcpy(peer_, &from, len);
      peer_len_ = len;
      have_peer_ = true;
    }
    return static_cast<std::size_t>(n);
  }
  ssize_t n = ::read(fd_, buf.data(), buf.size());
  if (n < 0 && errno == EINTR) return 0;
  if (n < 0) throw os_error("endpoint '" + spec_ + "': read");
  return static_cast<std::size_t>(n);
}

int Endpoint::local_port() const {
  if (!udp_) return 0;
  sockaddr_in a{};
  socklen_t len = sizeof a;
  if (::getsockname(fd_, reinterpret_cast<sockaddr*>(&a), &len) != 0) return 0;
  return ntohs(a.sin_port);
}

}  // namespace kestrel::link
