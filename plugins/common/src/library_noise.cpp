#include "kestrel/vision/library_noise.hpp"

#include <dlfcn.h>
#include <fcntl.h>
#include <sys/mman.h>
#include <unistd.h>

#include <atomic>
#include <cctype>
#include <cstdio>
#include <cstdlib>
#include <iostream>
#include <kestrel/log.hpp>
#include <mutex>
#include <string>
#include <string_view>
#include <thread>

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

// GLib's GLogLevelFlags, lowest bit first from G_LOG_LEVEL_ERROR (1 << 2); named as GLib's
// own handler names them. G_LOG_FLAG_FATAL is 1 << 1.
constexpr const char* kGlibLevels[] = {"ERROR", "CRITICAL", "WARNING", "Message", "INFO",
                                       "DEBUG"};
constexpr int kGlibFatal = (1 << 1) | (1 << 2);

// The capture under way (one at a time, under the capture mutex) and its thread: what GLib
// reports on that thread is the capturing node's, in its log, as what it prints to stderr
// there is. Not thread_local: a TLS block in this library, which plugins bring in by dlopen,
// took the process past glibc's spare TLS slots, and LeakSanitizer crashed at exit reading
// the threads' grown TLS vectors (see kestrel_test_util in tests/CMakeLists.txt).
std::atomic<std::thread::id> capture_thread{};
const NodeLog* capture_log = nullptr;       // written and read on capture_thread only
const std::string* capture_what = nullptr;  // the same

using GlibHandler = void (*)(const char*, int, const char*, void*);
using GlibSetDefault = GlibHandler (*)(GlibHandler, void*);
GlibSetDefault glib_set_default = nullptr;
GlibHandler glib_previous = nullptr;
// The standard error as it was when GLib's messages were routed, outside any capture: a
// capture points fd 2 at its memory file, whose text a fatal message would not live to see.
int glib_stderr = -1;

// A GLogFunc: (domain, GLogLevelFlags, message, user data). GLib aborts the process once a
// fatal message's handler returns: that one goes to the terminal as well, and as an error.
void glib_message(const char* domain, int level, const char* message, void*) noexcept {
  try {
    const bool fatal = (level & kGlibFatal) != 0;
    const bool captured = capture_thread.load(std::memory_order_relaxed) ==
                          std::this_thread::get_id();
    if (!fatal && !kestrel::log_enabled(LogLevel::kDebug) &&
        !(captured && capture_log->enabled(LogLevel::kDebug))) {
      return;
    }
    const char* name = "DEBUG";
    for (int bit = 0; bit < 6; ++bit) {
      if (level & (1 << (bit + 2))) {
        name = kGlibLevels[bit];
        break;
      }
    }
    const std::string line = std::string(domain ? domain : "GLib") + "-" + name + ": " +
                             (message ? message : "");
    if (fatal) {
      write_all(glib_stderr, line + "\n");
      kestrel::log(LogLevel::kError, line);
    } else if (captured) {
      capture_log->debug(*capture_what + ": " + line);
    } else {
      kestrel::log(LogLevel::kDebug, line);
    }
  } catch (...) {
    // Out of memory building the line: the message is lost, GLib's caller goes on.
  }
}

// At exit, before the log's own statics go, GLib's handler is what it was, unless someone set
// another after ours (GLib gives back no user data: the one restored gets none).
void restore_glib_handler() {
  GlibHandler now = glib_set_default(glib_previous, nullptr);
  if (now != &glib_message) glib_set_default(now, nullptr);
}

std::atomic<bool> glib_routed{false};

// route_glib_messages() with the capture mutex held, so that fd 2 is the real standard error.
void route_glib_messages_locked() {
  if (glib_routed.load(std::memory_order_relaxed)) return;
  // Looked up, not linked: GLib comes with OpenCV's video backends, which a process may load
  // later (a plugin that opens videos after one that only reads images); until then it has
  // nothing of GLib's to route, and the next capture looks again. By name, not RTLD_DEFAULT:
  // a plugin's libraries are loaded out of the global scope.
  void* glib = ::dlopen("libglib-2.0.so.0", RTLD_NOW | RTLD_NOLOAD);
  if (glib == nullptr) return;
  auto set = reinterpret_cast<GlibSetDefault>(::dlsym(glib, "g_log_set_default_handler"));
  if (set == nullptr) {
    ::dlclose(glib);
    return;
  }
  // GLib keeps the handler's address for the rest of the process: this library stays loaded
  // that long, even once the plugins that use it are unloaded.
  Dl_info self{};
  if (::dladdr(reinterpret_cast<void*>(&glib_message), &self) == 0 || !self.dli_fname ||
      ::dlopen(self.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE) == nullptr) {
    return;
  }
  glib_stderr = ::fcntl(2, F_DUPFD_CLOEXEC, 3);
  if (glib_stderr < 0) glib_stderr = 2;
  glib_set_default = set;
  glib_previous = set(&glib_message, nullptr);
  // Registered once the log's statics are made (the level check makes them), so it runs
  // before they are destroyed: a late message from a GStreamer thread then finds GLib's own
  // handler, not a log that is gone (or the one an embedding program had set).
  (void)kestrel::log_enabled(LogLevel::kDebug);
  std::atexit(&restore_glib_handler);
  glib_routed.store(true, std::memory_order_release);
}

}  // namespace

void route_glib_messages() {
  if (glib_routed.load(std::memory_order_acquire)) return;
  std::lock_guard lock(capture_mutex());
  route_glib_messages_locked();
}

LibraryNoise::LibraryNoise(const NodeLog& log, std::string what)
    : log_(log), what_(std::move(what)), lock_(capture_mutex()) {
  if (!glib_routed.load(std::memory_order_acquire)) route_glib_messages_locked();
  capture_log = &log_;
  capture_what = &what_;
  capture_thread.store(std::this_thread::get_id(), std::memory_order_relaxed);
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
  capture_thread.store(std::thread::id{}, std::memory_order_relaxed);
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
