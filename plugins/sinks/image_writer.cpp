#include <fcntl.h>
#include <unistd.h>

#include <cctype>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/atomic_file.hpp>
#include <kestrel/vision/overlay.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>

namespace {

namespace fs = std::filesystem;

// Writes frames or labelled samples as image files: numbered, or into one folder per class
// (the layout image_folder reads). Every file written is listed in dir's manifest, so that
// `clear` deletes what image_writer wrote there and nothing else: `--set save.dir=..` once
// pointed at a parent folder must not wipe it.
class ImageWriter final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Writes each image to a file: mode numbered, dir/<prefix><seq>.<format>; mode\n"
        "classes, dir/<label name>/<prefix><seq>.<format> (needs `label`), the layout\n"
        "image_folder reads. Each file is written beside its name and renamed into place, so\n"
        "none is ever half-written; a failed write fails the run. Every file written is\n"
        "listed in dir/.kestrel-image_writer.list; with `clear`, the listed files that have\n"
        "this node's naming (prefix, format) are deleted first, and nothing else. With\n"
        "`overlay`, the optional inputs are drawn on a copy; with `every` N, only the images of\n"
        "sequence numbers divisible by N are written. `durable` false skips the two fsyncs per\n"
        "file (~10 ms each here) for one syncfs at the end of the run: a file is still renamed\n"
        "into place whole, but a power cut during the run may leave one empty. Metrics:\n"
        "files, cleared.\n"
        "  {\"id\": \"save\", \"type\": \"image_writer\",\n"
        "   \"inputs\": {\"image\": \"camera.image\", \"label\": \"camera.label\"},\n"
        "   \"params\": {\"dir\": \"../data/cap/train\", \"mode\": \"classes\"}}");
    s.input<kestrel::Image>("image").doc("any encoding cv::imencode writes in `format`");
    s.input<kestrel::vision::Label>("label").optional().doc("classes mode: the folder");
    kestrel::vision::declare_overlay_inputs(s);
    s.param<fs::path>("dir", fs::path(), "output folder (created)").required();
    s.param("mode", "numbered", "file layout").choices({"numbered", "classes"});
    s.param("prefix", "", "file name prefix");
    s.param("format", "png", "image format").choices({"png", "jpg", "bmp", "pgm", "ppm"});
    s.param<bool>("overlay", false, "draw the overlay inputs");
    s.param<bool>("clear", false, "first delete the files image_writer listed as written here");
    s.param<bool>("durable", true,
                  "fsync each file and its folder; false: one syncfs at the end (data sets)");
    s.param<int>("every", 1, "write the images of every Nth sequence number (seq % N == 0)")
        .range(1, 1 << 30);
  }
  void configure(const kestrel::Params& p) override {
    dir_ = p.get<fs::path>("dir");
    classes_ = p.get<std::string>("mode") == "classes";
    prefix_ = p.get<std::string>("prefix");
    format_ = p.get<std::string>("format");
    overlay_ = p.get<bool>("overlay");
    clear_ = p.get<bool>("clear");
    every_ = static_cast<std::uint64_t>(p.get<int>("every"));
    durable_ = p.get<bool>("durable");
    if (dir_.empty()) throw kestrel::Error(kestrel::ErrorCode::kParam, "dir is required");
  }
  ~ImageWriter() override {
    if (manifest_fd_ >= 0) ::close(manifest_fd_);
  }
  void start() override {
    std::error_code ec;
    fs::create_directories(dir_, ec);
    if (ec) {
      throw kestrel::Error(kestrel::ErrorCode::kIo,
                           "cannot create '" + dir_.string() + "': " + ec.message());
    }
    manifest_ = dir_ / ".kestrel-image_writer.list";
    {
      std::ifstream in(manifest_);
      for (std::string line; std::getline(in, line);) {
        if (!line.empty()) listed_.insert(line);
      }
    }
    if (clear_) clear();
  }
  void stop() override {
    if (manifest_fd_ >= 0) ::close(manifest_fd_);
    manifest_fd_ = -1;
    // Not durable: the files of the run are synced together, once, at its end.
    if (!durable_ && files_ > 0) {
      int fd = ::open(dir_.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
      int err = fd < 0 || ::syncfs(fd) != 0 ? errno : 0;
      if (fd >= 0) ::close(fd);
      if (err) {
        throw kestrel::Error(kestrel::ErrorCode::kIo,
                             "cannot sync '" + dir_.string() + "': " + std::strerror(err));
      }
    }
  }
  void process(kestrel::Context& ctx) override {
    // By sequence number, not by arrival: runs that drop frames still write the same ones.
    if (ctx.header().seq % every_ != 0) return;
    auto image = ctx.input<kestrel::Image>("image");
    fs::path folder = dir_;
    if (classes_) {
      auto label = ctx.input<kestrel::vision::Label>("label");
      if (!label)
        throw kestrel::Error(kestrel::ErrorCode::kNode, "mode classes needs `label` wired");
      if (label->name.empty() || label->name.find('/') != std::string::npos ||
          label->name[0] == '.') {
        throw kestrel::Error(kestrel::ErrorCode::kNode,
                             "label '" + label->name + "' cannot name a folder");
      }
      folder /= label->name;
      if (made_.insert(label->name).second) fs::create_directories(folder);
    }
    char seq[32];
    std::snprintf(seq, sizeof seq, "%06llu", static_cast<unsigned long long>(ctx.header().seq));
    std::string name = prefix_ + seq + "." + format_;
    fs::path file = folder / name;
    cv::Mat pixels = overlay_ ? kestrel::vision::draw_overlay(
                                    *image, kestrel::vision::read_overlay_inputs(ctx).overlay)
                              : image->mat;
    std::vector<unsigned char> bytes;
    if (!cv::imencode("." + format_, pixels, bytes)) {
      throw kestrel::Error(
          kestrel::ErrorCode::kNode,
          "cannot encode a " + std::to_string(pixels.channels()) + "-channel image as " + format_);
    }
    // Listed before it exists: a crash in between leaves a name that a clear skips.
    list(classes_ ? fs::path(folder.filename()) / name : fs::path(name));
    kestrel::vision::write_file_atomic(
        file, std::string_view(reinterpret_cast<const char*>(bytes.data()), bytes.size()),
        durable_);
    ctx.metric("files", ++files_);
  }

 private:
  fs::path dir_;
  bool classes_ = false, overlay_ = false, clear_ = false;
  std::uint64_t every_ = 1;
  bool durable_ = true;
  std::string prefix_, format_;
  // Whether `rel` (a manifest line) has this node's naming: [<label>/]<prefix><digits>.<format>,
  // inside dir.
  bool ours(const std::string& rel) const {
    std::string_view v = rel, label;
    if (auto slash = v.find('/'); slash != std::string_view::npos) {
      label = v.substr(0, slash);
      v.remove_prefix(slash + 1);
      if (label.empty() || label[0] == '.') return false;
    }
    std::string ext = "." + format_;
    if (v.find('/') != std::string_view::npos || v.substr(0, prefix_.size()) != prefix_ ||
        v.size() <= prefix_.size() + ext.size() || v.substr(v.size() - ext.size()) != ext) {
      return false;
    }
    std::string_view digits = v.substr(prefix_.size(), v.size() - prefix_.size() - ext.size());
    for (char c : digits) {
      if (!std::isdigit(static_cast<unsigned char>(c))) return false;
    }
    return true;
  }
  void clear() {
    std::int64_t deleted = 0;
    std::set<std::string> kept;
    for (const auto& rel : listed_) {
      std::error_code ec;
      const fs::path file = dir_ / rel;
      if (!ours(rel)) {
        if (fs::exists(file, ec)) kept.insert(rel);  // another image_writer's
        continue;
      }
      if (!fs::is_regular_file(fs::symlink_status(file, ec))) continue;
      if (!fs::remove(file, ec) && ec) {
        throw kestrel::Error(kestrel::ErrorCode::kIo,
                             "clear: cannot delete '" + file.string() + "': " + ec.message());
      }
      ++deleted;
    }
    std::string text;
    for (const auto& rel : kept) text += rel + "\n";
    kestrel::vision::write_file_atomic(manifest_, text);
    listed_ = std::move(kept);
    context().metric("cleared", deleted);
    context().log().info("clear deleted " + std::to_string(deleted) +
                         " file(s) it had written in '" + dir_.string() + "'");
  }
  // Appends `rel` to the manifest (once). Opened on the first file, after every node started:
  // another writer's clear of the same folder replaces the manifest in its start.
  void list(const fs::path& rel) {
    if (!listed_.insert(rel.string()).second) return;
    if (manifest_fd_ < 0) {
      manifest_fd_ = ::open(manifest_.c_str(), O_WRONLY | O_APPEND | O_CREAT | O_CLOEXEC, 0666);
      if (manifest_fd_ < 0) manifest_failed(rel, errno);
    }
    std::string line = rel.string() + "\n";
    ssize_t n = ::write(manifest_fd_, line.data(), line.size());
    // A short write to a regular file means the disk or the size limit ran out.
    if (n != ssize_t(line.size())) manifest_failed(rel, n < 0 ? errno : ENOSPC);
  }
  [[noreturn]] void manifest_failed(const fs::path& rel, int err) {
    listed_.erase(rel.string());
    throw kestrel::Error(kestrel::ErrorCode::kIo,
                         "cannot write '" + manifest_.string() + "': " + std::strerror(err));
  }

  fs::path manifest_;
  std::set<std::string> listed_;
  int manifest_fd_ = -1;
  std::set<std::string> made_;
  std::int64_t files_ = 0;
};

}  // namespace

KESTREL_NODE(ImageWriter, "image_writer");
