// A byte link to another system: a UDP socket or a serial device, named by one string.
//   udp:HOST:PORT         sends datagrams to HOST:PORT (an IPv4 address or a name); reads
//                         what comes back to the local port
//   udpin:PORT            listens on PORT (all interfaces; 0: a free one, see local_port);
//                         sends to whoever sent to it last
//   serial:PATH[:BAUD]    a tty, raw 8N1 (default 57600 baud)
// Example:
//   kestrel::link::Endpoint fc("udp:127.0.0.1:14540");
//   fc.send(bytes);
#pragma once

#include <chrono>
#include <cstdint>
#include <span>
#include <string>

namespace kestrel::link {

/// Not safe to use from two threads at once: callers serialize their sends and receives.
class Endpoint {
 public:
  /// Opens `spec`; throws kestrel::Error: kParam for a malformed spec (saying what is
  /// expected), kIo when the socket or device cannot be opened (saying why).
  explicit Endpoint(const std::string& spec);
  ~Endpoint();
  Endpoint(const Endpoint&) = delete;
  Endpoint& operator=(const Endpoint&) = delete;

  /// Sends all of `bytes` (one datagram over UDP); throws kestrel::Error (kIo) on failure.
  /// A udpin endpoint that has heard from nobody yet drops them and returns false.
  bool send(std::span<const std::uint8_t> bytes);
  /// Waits up to `timeout` for bytes and reads what is there into `buf`: the count, 0 when
  /// nothing came.
  std::size_t receive(std::span<std::uint8_t> buf, std::chrono::milliseconds timeout);
  /// The local UDP port (for udp: the one the system chose), or 0 for a serial device.
  int local_port() const;
  const std::string& spec() const { return spec_; }

 private:
  std::string spec_;
  int fd_ = -1;
  bool udp_ = false, listen_ = false, have_peer_ = false;
  alignas(16) unsigned char peer_[128] = {};  // a sockaddr_storage's worth
  unsigned peer_len_ = 0;
};

}  // namespace kestrel::link
