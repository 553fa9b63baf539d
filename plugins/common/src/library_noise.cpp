#include "kestrel/vision/library_noise.hpp"

#include <fcntl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <cctype>
#include <cstdio>
#include <iostream>
#include <kestrel/log.hpp>
#include <string_view>

namespace kestrel::vision {

namespace {

std::mutex& capture_mutex() {
  static std::mutex mu;
  return mu;
}

// One memory file for every capture, emptied each time (under the capture mutex).
int memory_file() {
  static int fd = ::memfd_create("kestrel-stderr", MFD_CLOEXEC);
  return fd;
}

void flush_streams() {
  std::cerr.flush();
  std::clog.flush();
  std::fflush(stderr);
}

// The runner's log pattern is "[%H:%M:%S.%e] [%^%l%$] %v" (core/cli/main.cpp).
bool kestrel_line(std::string_view l) {
  static constexpr std::string_view shape = "[00:00:00.000] [";
  if (l.size() < shape.size()) return false;
  for (std::size_t i = 0; i < shape.size(); ++i) {
    bool digit = std::isdigit(static_cast<unsigned char>(l[i])) != 0;
    if (shape[i] == '0' ? !digit : l[i] != shape[i]) return false;
  }
  return true;
}

void write_all(int fd, std::string_view s) {
  while (!s.empty()) {
    ssize_t n = ::write(fd, s.data(), s.size());
    if (n <= 0) return;  // the terminal is gone; nothing better to do with the line
    s.remove_prefix(std::size_t(n));
  }
}

}  // namespace

LibraryNoise::LibraryNoise(const NodeLog& log, std::string what)
    : log_(log), what_(std::move(what)), lock_(capture_mutex()) {
  int mem = memory_file();
  if (mem < 0 || ::ftruncate(mem, 0) != 0 || ::lseek(mem, 0, SEEK_SET) != 0) return;
  flush_streams();
  saved_ = ::fcntl(2, F_DUPFD_CLOEXEC, 3);
  if (saved_ >= 0 && ::dup2(mem, 2) < 0) {
    ::close(saved_);
    saved_ = -1;
  }
}

LibraryNoise::~LibraryNoise() {
  if (saved_ < 0) return;
  flush_streams();
  ::dup2(saved_, 2);
  ::close(saved_);
  int mem = memory_file();
  off_t size = ::lseek(mem, 0, SEEK_CUR);
  if (size <= 0) return;
  constexpr off_t kMax = 256 * 1024;  // a runaway library is not worth more of the log
  std::string text(std::size_t(std::min(size, kMax)), '\0');
  ssize_t got = ::pread(mem, text.data(), text.size(), 0);
  text.resize(got > 0 ? std::size_t(got) : 0);
  const bool debug = log_.enabled(LogLevel::kDebug);
  std::string_view rest = text;
  while (!rest.empty()) {
    std::size_t end = rest.find('\n');
    std::string_view line = rest.substr(0, end);
    rest.remove_prefix(end == std::string_view::npos ? rest.size() : end + 1);
    if (kestrel_line(line)) {
      write_all(2, std::string(line) + "\n");
      continue;
    }
    while (!line.empty() && std::isspace(static_cast<unsigned char>(line.back())))
      line.remove_suffix(1);
    if (debug && !line.empty()) log_.debug(what_ + ": " + std::string(line));
  }
}

}  // namespace kestrel::vision
