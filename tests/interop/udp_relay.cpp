// A lossy, slow link between two network namespaces, for the split mission's test: this
// kernel has no netem qdisc. Each --map LISTEN=TARGET@FROM takes the datagrams that arrive on
// LISTEN (address:port), drops each with probability --loss, and sends the rest after --delay-ms
// to TARGET (address:port) from the address FROM, out of the port the datagram came from when
// the relay listens on FROM at that port too (so replies to the source find their way back), or
// an ephemeral one. Runs until SIGTERM; prints "relayed N dropped M" on stderr at the end.
//   udp_relay --delay-ms 20 --loss 0.05 --seed 1 --map 10.0.2.1:7410=10.0.1.2:7410@10.0.1.1 ...
#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <map>
#include <random>
#include <string>
#include <vector>

namespace {

using Clock = std::chrono::steady_clock;
volatile sig_atomic_t g_stop = 0;

sockaddr_in address(const std::string& host_port) {
  sockaddr_in a{};
  a.sin_family = AF_INET;
  auto colon = host_port.rfind(':');
  std::string host = colon == std::string::npos ? host_port : host_port.substr(0, colon);
  int port = colon == std::string::npos ? 0 : std::atoi(host_port.c_str() + colon + 1);
  if (inet_pton(AF_INET, host.c_str(), &a.sin_addr) != 1) {
    std::fprintf(stderr, "udp_relay: bad address '%s'\n", host_port.c_str());
    std::exit(2);
  }
  a.sin_port = htons(static_cast<std::uint16_t>(port));
  return a;
}

int bound_socket(const sockaddr_in& a) {
  int fd = socket(AF_INET, SOCK_DGRAM, 0);
  int big = 4 << 20;
  setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &big, sizeof big);
  setsockopt(fd, SOL_SOCKET, SO_SNDBUF, &big, sizeof big);
  if (bind(fd, reinterpret_cast<const sockaddr*>(&a), sizeof a) != 0) {
    char buf[64];
    inet_ntop(AF_INET, &a.sin_addr, buf, sizeof buf);
    std::fprintf(stderr, "udp_relay: cannot bind %s:%d: %s\n", buf, ntohs(a.sin_port),
                 std::strerror(errno));
    std::exit(1);
  }
  return fd;
}

struct Map {
  int listen_fd;
  sockaddr_in target;
  in_addr from;
  int ephemeral_fd;
};

struct Pending {
  Clock::time_point due;
  int fd;
  sockaddr_in target;
  std::vector<char> data;
};

}  // namespace

int main(int argc, char** argv) {
  double delay_ms = 0, loss = 0;
  unsigned seed = 1;
  std::vector<std::string> specs;
  for (int i = 1; i + 1 < argc; i += 2) {
    std::string k = argv[i];
    if (k == "--delay-ms") delay_ms = std::atof(argv[i + 1]);
    else if (k == "--loss") loss = std::atof(argv[i + 1]);
    else if (k == "--seed") seed = static_cast<unsigned>(std::atoi(argv[i + 1]));
    else if (k == "--map") specs.emplace_back(argv[i + 1]);
    else {
      std::fprintf(stderr, "udp_relay: unknown option %s\n", k.c_str());
      return 2;
    }
  }
  std::vector<Map> maps;
  std::map<std::pair<std::uint32_t, std::uint16_t>, int> listening;  // (addr, port) -> fd
  for (const auto& s : specs) {
    auto eq = s.find('='), at = s.find('@');
    if (eq == std::string::npos || at == std::string::npos || at < eq) {
      std::fprintf(stderr, "udp_relay: --map wants LISTEN=TARGET@FROM, got '%s'\n", s.c_str());
      return 2;
    }
    sockaddr_in l = address(s.substr(0, eq));
    Map m{bound_socket(l), address(s.substr(eq + 1, at - eq - 1)), address(s.substr(at + 1)).sin_addr, -1};
    sockaddr_in e{};
    e.sin_family = AF_INET;
    e.sin_addr = m.from;
    m.ephemeral_fd = bound_socket(e);
    listening[{l.sin_addr.s_addr, l.sin_port}] = m.listen_fd;
    maps.push_back(m);
  }
  signal(SIGTERM, [](int) { g_stop = 1; });
  signal(SIGINT, [](int) { g_stop = 1; });
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  const auto delay = std::chrono::microseconds(static_cast<long>(delay_ms * 1000));
  std::deque<Pending> queue;  // one delay for all: due times in arrival order
  std::vector<pollfd> fds;
  for (const auto& m : maps) fds.push_back({m.listen_fd, POLLIN, 0});
  long relayed = 0, dropped = 0;
  std::vector<char> buf(65536);
  while (!g_stop) {
    int timeout_ms = 100;
    if (!queue.empty()) {
      auto left = std::chrono::duration_cast<std::chrono::milliseconds>(queue.front().due -
                                                                        Clock::now());
      timeout_ms = static_cast<int>(std::max<long>(0, left.count()));
    }
    poll(fds.data(), fds.size(), timeout_ms);
    for (std::size_t i = 0; i < fds.size(); ++i) {
      if (!(fds[i].revents & POLLIN)) continue;
      for (;;) {
        sockaddr_in src{};
        socklen_t len = sizeof src;
        ssize_t n = recvfrom(fds[i].fd, buf.data(), buf.size(), MSG_DONTWAIT,
                             reinterpret_cast<sockaddr*>(&src), &len);
        if (n <= 0) break;
        if (u(rng) < loss) {
          ++dropped;
          continue;
        }
        const Map& m = maps[i];
        auto same_port = listening.find({m.from.s_addr, src.sin_port});
        int out = same_port != listening.end() ? same_port->second : m.ephemeral_fd;
        queue.push_back({Clock::now() + delay, out, m.target, {buf.data(), buf.data() + n}});
      }
    }
    const auto now = Clock::now();
    while (!queue.empty() && queue.front().due <= now) {
      const Pending& p = queue.front();
      sendto(p.fd, p.data.data(), p.data.size(), 0, reinterpret_cast<const sockaddr*>(&p.target),
             sizeof p.target);
      ++relayed;
      queue.pop_front();
    }
  }
  std::fprintf(stderr, "relayed %ld dropped %ld\n", relayed, dropped);
  return 0;
}
