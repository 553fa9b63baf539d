// Decoders that print: libpng, OpenCV, FFmpeg and GStreamer write warnings straight to the
// standard error, bypassing Kestrel's log. This routes them through it at debug level.
#pragma once

#include <kestrel/log.hpp>
#include <mutex>
#include <string>

namespace kestrel::vision {

/// While alive, the process's standard error (fd 2) goes to a memory file; when it ends,
/// what a library printed there meanwhile is logged at debug level to the node's `log`, each
/// line prefixed with `what` (what the node was doing), and the terminal sees none of it. Kestrel's
/// own log lines that another thread wrote in the window (they start `[HH:MM:SS.mmm] [`, the
/// runner's pattern) are passed on to the real standard error unchanged. Captures are serialised
/// across the process; keep them around one library call (an open, a decode), since other threads'
/// writes to stderr wait for the window to close to be seen.
///
/// OpenCV 4.6 has no log callback and libpng's default handler prints with fprintf, so
/// redirecting the file descriptor is the one way that catches them all. GLib's messages
/// (GStreamer's warnings and criticals) are routed apart, by route_glib_messages(), which the
/// first capture calls: GStreamer's streaming threads print them too, after the call that
/// started those threads has returned and its capture has ended.
///
/// @code
/// cv::Mat m;
/// {
///   kestrel::vision::LibraryNoise quiet(ctx.log(), "decoding '" + file + "'");
///   m = cv::imread(file);
/// }
/// @endcode
class LibraryNoise {
 public:
  LibraryNoise(const kestrel::NodeLog& log, std::string what);
  ~LibraryNoise();
  LibraryNoise(const LibraryNoise&) = delete;
  LibraryNoise& operator=(const LibraryNoise&) = delete;

 private:
  const kestrel::NodeLog& log_;
  std::string what_;
  std::unique_lock<std::mutex> lock_;
  int saved_ = -1;
};

/// From now until the process exits, GLib's default log handler writes to Kestrel's log at
/// debug level ("GStreamer-CRITICAL: ...") instead of the standard error, from any thread: on
/// a thread inside a LibraryNoise, to that node's log with its `what`, as the capture does. A
/// fatal message (GLib aborts after it) is logged as an error and also written to the
/// standard error as it was when routing began, not to a capture's memory file. At exit the
/// handler it replaced comes back (without its user data, which GLib does not give back),
/// unless another was set after it. Idempotent and thread-safe; in a process that has not
/// loaded GLib yet it does nothing, and the next call looks again.
void route_glib_messages();

}  // namespace kestrel::vision
