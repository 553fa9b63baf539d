// Files that appear whole or not at all: what every writer node uses.
#pragma once

#include <filesystem>
#include <kestrel/log.hpp>
#include <string>
#include <string_view>

namespace kestrel::vision {

/// The part file of `target`: hidden, beside it, keeping its extension (an encoder picks the
/// format by it), e.g. `out/.clip.part.avi` for `out/clip.avi`. Readers that skip dot files
/// (image_folder) never see a half-written file.
std::filesystem::path part_path(const std::filesystem::path& target);

/// Moves a complete part file (one an encoder wrote itself) over `target`: fsync the part,
/// rename, fsync the folder, so that after a power cut the target is the old file or the new
/// one. On failure the part is removed, `target` left as it was, and kestrel::Error (kIo)
/// names the target and strerror(errno). Not `durable`: no fsync, only the rename, which
/// readers still see as atomic; after a power cut the target may be empty, so the caller
/// syncs later (image_writer: one syncfs at the end of a run; an fsync costs ~10 ms a file).
void commit_part(const std::filesystem::path& part, const std::filesystem::path& target,
                 bool durable = true);

/// A file written to its part file and renamed over `target` only by commit(): a failed write
/// (ENOSPC, EFBIG, EIO), a failed run or a crash never replaces a good `target` with a partial
/// one. Writes are buffered; every failure throws kestrel::Error (kIo) naming the target and
/// strerror(errno), and after one the file can no longer be committed. A target that exists
/// and is not a regular file (/dev/stdout, a FIFO) is written in place: there is nothing to
/// rename.
///
/// @code
/// kestrel::vision::AtomicFile f("log.jsonl");   // writes log.jsonl's part file
/// f.write("{}\n");
/// f.commit();                                   // or the destructor discards it
/// @endcode
class AtomicFile {
 public:
  /// Creates the target's folder and opens the part file (truncated).
  explicit AtomicFile(std::filesystem::path target);
  /// Discards the part file unless committed.
  ~AtomicFile();
  AtomicFile(const AtomicFile&) = delete;
  AtomicFile& operator=(const AtomicFile&) = delete;

  /// Appends `bytes` (buffered; a full buffer is written through).
  void write(std::string_view bytes);
  /// Writes the buffer through to the kernel.
  void flush();
  /// flush, fsync (if `durable`), close, then commit_part over the target.
  void commit(bool durable = true);
  /// Closes and removes the part file; the target is left as it was. Never throws.
  void discard() noexcept;

  const std::filesystem::path& target() const { return target_; }

 private:
  [[noreturn]] void fail(const std::string& what, int err);
  void check_open() const;

  std::filesystem::path target_, part_;
  int fd_ = -1;
  bool in_place_ = false, failed_ = false, done_ = false;
  std::string buffer_;
};

/// What a writer logs (warn, to its node's `log`) when it discards its output because the
/// run failed: it left `target` as it was.
void log_discarded(const kestrel::NodeLog& log, const std::filesystem::path& target);

/// How a writer ends its file at stop: discarded (and log_discarded) when the run failed,
/// else committed.
void finish_run_file(AtomicFile& file, bool run_failed, const kestrel::NodeLog& log,
                     const std::filesystem::path& target);

/// Writes `bytes` as the whole of `target`, atomically (AtomicFile in one go).
void write_file_atomic(const std::filesystem::path& target, std::string_view bytes,
                       bool durable = true);

}  // namespace kestrel::vision
