#include <cstdio>
#include <filesystem>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/overlay.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgcodecs.hpp>
#include <set>

namespace {

namespace fs = std::filesystem;

// Writes frames or labelled samples as image files: numbered, or into one folder per class
// (the layout image_folder reads).
class ImageWriter final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Writes each image to a file: mode numbered, dir/<prefix><seq>.<format>; mode\n"
        "classes, dir/<label name>/<prefix><seq>.<format> (needs `label`), the layout\n"
        "image_folder reads. Each file is written beside its name and renamed into place, so\n"
        "none is ever half-written. With `overlay`, the optional inputs are drawn on a copy;\n"
        "with `clear`, earlier files of `format` under dir are deleted first.\n"
        "  {\"id\": \"save\", \"type\": \"image_writer\",\n"
        "   \"inputs\": {\"image\": \"camera.image\", \"label\": \"camera.label\"},\n"
        "   \"params\": {\"dir\": \"../data/cap/train\", \"mode\": \"classes\"}}");
    s.input<kestrel::Image>("image");
    s.input<kestrel::vision::Label>("label").optional().doc("classes mode: the folder");
    kestrel::vision::declare_overlay_inputs(s);
    s.param<fs::path>("dir", fs::path(), "output folder (created)");
    s.param("mode", "numbered", "file layout").choices({"numbered", "classes"});
    s.param("prefix", "", "file name prefix");
    s.param("format", "png", "image format").choices({"png", "jpg", "bmp", "pgm", "ppm"});
    s.param<bool>("overlay", false, "draw the overlay inputs");
    s.param<bool>("clear", false, "first delete the `format` files in dir and its subfolders");
  }
  void configure(const kestrel::Params& p) override {
    dir_ = p.get<fs::path>("dir");
    classes_ = p.get<std::string>("mode") == "classes";
    prefix_ = p.get<std::string>("prefix");
    format_ = p.get<std::string>("format");
    overlay_ = p.get<bool>("overlay");
    clear_ = p.get<bool>("clear");
    if (dir_.empty()) throw kestrel::Error(kestrel::ErrorCode::kParam, "dir is required");
  }
  void start() override {
    std::error_code ec;
    if (clear_ && fs::is_directory(dir_, ec)) {
      // Only files this writer could have made: a rerun with fewer samples leaves no strays.
      for (const auto& e : fs::recursive_directory_iterator(dir_)) {
        if (e.is_regular_file() && e.path().extension() == "." + format_) fs::remove(e.path(), ec);
      }
    }
    fs::create_directories(dir_, ec);
    if (ec) {
      throw kestrel::Error(kestrel::ErrorCode::kIo,
                           "cannot create '" + dir_.string() + "': " + ec.message());
    }
  }
  void process(kestrel::Context& ctx) override {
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
    fs::path file = folder / (prefix_ + seq + "." + format_);
    fs::path tmp = folder / ("." + prefix_ + seq + ".part." + format_);
    cv::Mat pixels = overlay_ ? kestrel::vision::draw_overlay(
                                    *image, kestrel::vision::read_overlay_inputs(ctx).overlay)
                              : image->mat;
    if (!cv::imwrite(tmp.string(), pixels)) {
      std::error_code ec;
      fs::remove(tmp, ec);
      throw kestrel::Error(kestrel::ErrorCode::kIo, "cannot write '" + file.string() + "'");
    }
    fs::rename(tmp, file);
    ctx.metric("files", ++files_);
  }

 private:
  fs::path dir_;
  bool classes_ = false, overlay_ = false, clear_ = false;
  std::string prefix_, format_;
  std::set<std::string> made_;
  std::int64_t files_ = 0;
};

}  // namespace

KESTREL_NODE(ImageWriter, "image_writer");
