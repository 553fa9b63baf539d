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
/// redirecting the file descriptor is the one way that catches them all.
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

}  // namespace kestrel::vision
