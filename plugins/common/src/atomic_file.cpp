#include "kestrel/vision/atomic_file.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <kestrel/error.hpp>
#include <kestrel/log.hpp>

namespace kestrel::vision {

namespace fs = std::filesystem;

namespace {

constexpr std::size_t kBuffer = 64 * 1024;

[[noreturn]] void io_error(const fs::path& target, const std::string& what, int err) {
  throw Error(ErrorCode::kIo,
              "cannot " + what + " '" + target.string() + "': " + std::strerror(err));
}

// fsync of a folder makes a rename durable; file systems that cannot sync folders say EINVAL.
int sync_folder(const fs::path& file) {
  fs::path dir = file.has_parent_path() ? file.parent_path() : fs::path(".");
  int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return errno;
  int err = ::fsync(fd) == 0 || errno == EINVAL ? 0 : errno;
  ::close(fd);
  return err;
}

}  // namespace

fs::path part_path(const fs::path& target) {
  return target.parent_path() /
         ("." + target.stem().string() + ".part" + target.extension().string());
}

void commit_part(const fs::path& part, const fs::path& target, bool durable) {
  int err = 0;
  if (durable) {
    int fd = ::open(part.c_str(), O_RDONLY | O_CLOEXEC);
    err = fd < 0 ? errno : 0;
    if (fd >= 0 && ::fsync(fd) != 0) err = errno;
    if (fd >= 0) ::close(fd);
  }
  if (!err && ::rename(part.c_str(), target.c_str()) != 0) err = errno;
  if (err) {
    ::unlink(part.c_str());
    io_error(target, "write", err);
  }
  // The new file is in place; a folder that cannot be synced leaves it there, named.
  if (durable && (err = sync_folder(target))) io_error(target, "sync the folder of", err);
}

AtomicFile::AtomicFile(fs::path target) : target_(std::move(target)) {
  std::error_code ec;
  // Devices, FIFOs and what /dev and /proc name (/dev/stdout links to whatever fd 1 is,
  // perhaps a regular file) are written in place: they cannot be replaced by a rename. A
  // symlink to a regular file is replaced at its target, not turned into a file itself.
  const std::string name = target_.string();
  const bool special = name.rfind("/dev/", 0) == 0 || name.rfind("/proc/", 0) == 0;
  if (!special && fs::is_symlink(fs::symlink_status(target_, ec))) {
    fs::path resolved = fs::canonical(target_, ec);
    if (!ec) target_ = resolved;
  }
  if (special || (fs::exists(target_, ec) && !fs::is_regular_file(target_, ec))) {
    in_place_ = true;
    fd_ = ::open(target_.c_str(), O_WRONLY | O_CLOEXEC);
    if (fd_ < 0) io_error(target_, "open", errno);
    return;
  }
  if (target_.has_parent_path()) {
    fs::create_directories(target_.parent_path(), ec);
    if (ec) {
      throw Error(ErrorCode::kIo,
                  "cannot create the folder of '" + target_.string() + "': " + ec.message());
    }
  }
  part_ = part_path(target_);
  fd_ = ::open(part_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0666);
  if (fd_ < 0) io_error(target_, "write", errno);
  buffer_.reserve(kBuffer);
}

AtomicFile::~AtomicFile() {
  if (!done_) discard();
}

void AtomicFile::fail(const std::string& what, int err) {
  failed_ = true;
  io_error(target_, what, err);
}

void AtomicFile::write(std::string_view bytes) {
  check_open();
  buffer_.append(bytes);
  if (buffer_.size() >= kBuffer) flush();
}

void AtomicFile::check_open() const {
  if (failed_) {
    throw Error(ErrorCode::kIo, "'" + target_.string() + "': an earlier write failed");
  }
  if (done_) throw Error(ErrorCode::kIo, "'" + target_.string() + "' is closed");
}

void AtomicFile::flush() {
  check_open();
  std::size_t at = 0;
  while (at < buffer_.size()) {
    ssize_t n = ::write(fd_, buffer_.data() + at, buffer_.size() - at);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0) fail("write", errno);
    at += std::size_t(n);
  }
  buffer_.clear();
}

void AtomicFile::commit(bool durable) {
  flush();
  // A device or FIFO may not sync; its writes were checked.
  if (durable && ::fsync(fd_) != 0 && !(in_place_ && (errno == EINVAL || errno == EROFS))) {
    fail("write", errno);
  }
  int fd = fd_;
  fd_ = -1;
  if (::close(fd) != 0) fail("write", errno);
  done_ = true;
  if (!in_place_) commit_part(part_, target_, durable);
}

void AtomicFile::discard() noexcept {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
  if (!in_place_ && !done_ && !part_.empty()) ::unlink(part_.c_str());
  done_ = true;
  buffer_.clear();
}

void log_discarded(const NodeLog& log, const fs::path& target) {
  log.warn("the run failed; '" + target.string() + "' left as it was");
}

void finish_run_file(AtomicFile& file, bool run_failed, const NodeLog& log,
                     const fs::path& target) {
  if (run_failed) {
    file.discard();
    log_discarded(log, target);
  } else {
    file.commit();
  }
}

void write_file_atomic(const fs::path& target, std::string_view bytes, bool durable) {
  AtomicFile f(target);
  f.write(bytes);
  f.commit(durable);
}

}  // namespace kestrel::vision
