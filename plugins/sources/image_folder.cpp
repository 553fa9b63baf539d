#include <algorithm>
#include <filesystem>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/library_noise.hpp>
#include <kestrel/vision/random.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

namespace {

namespace fs = std::filesystem;

// A labelled data set as the AR.Drone paper keeps it: one folder per class (cap, other),
// images inside. Emits each image with its class, in order or shuffled.
class ImageFolder final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Reads a labelled image data set: every subfolder of `dir` is a class (sorted names\n"
        "give the class ids), every file in it a sample. An unreadable or corrupt file is\n"
        "skipped with a warning and counted (metric `skipped`). Ends after one pass unless\n"
        "`loop`; `shuffle` reorders each pass from `seed`.\n"
        "  {\"id\": \"data\", \"type\": \"image_folder\",\n"
        "   \"params\": {\"dir\": \"../data/cap/train\", \"shuffle\": true, \"seed\": 1}}");
    // Each file's own size: not declared.
    s.output<kestrel::Image>("image")
        .encodings_from([](const kestrel::Params& p) {
          return std::vector<std::string>{p.get<std::string>("color") == "gray" ? "mono8" : "bgr8"};
        })
        .doc("bgr8 or mono8 as `color` says");
    s.output<kestrel::vision::Label>("label").doc("the sample's class");
    s.param<fs::path>("dir", fs::path(), "data set folder, one subfolder per class")
        .existing_dir()
        .required();
    s.param<bool>("shuffle", false, "visit samples in a random order");
    s.param<std::int64_t>("seed", 1, "seed of the shuffle").range(0, 1e15);
    s.param<bool>("loop", false, "start again after the last sample");
    s.param("color", "bgr", "decode as colour or gray").choices({"bgr", "gray"});
  }
  void configure(const kestrel::Params& p) override {
    dir_ = p.get<fs::path>("dir");
    shuffle_ = p.get<bool>("shuffle");
    loop_ = p.get<bool>("loop");
    gray_ = p.get<std::string>("color") == "gray";
    rng_ =
        std::make_unique<kestrel::vision::SplitMix64>(std::uint64_t(p.get<std::int64_t>("seed")));
    std::error_code ec;
    if (!fs::is_directory(dir_, ec)) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           "dir '" + dir_.string() + "' is not a folder");
    }
  }
  void start() override {
    // Files beside the class folders, or in folders below them, are not samples; a user who
    // put them there expects them read, so they are counted and named in a warning.
    std::vector<fs::path> classes;
    std::int64_t top = 0, deeper = 0;
    for (const auto& e : fs::directory_iterator(dir_)) {
      if (hidden(e.path())) continue;
      if (e.is_directory()) {
        classes.push_back(e.path());
      } else if (e.is_regular_file()) {
        ++top;
      }
    }
    std::sort(classes.begin(), classes.end());
    for (std::size_t c = 0; c < classes.size(); ++c) {
      std::vector<fs::path> files;
      for (const auto& e : fs::directory_iterator(classes[c])) {
        if (hidden(e.path())) continue;
        if (e.is_regular_file()) {
          files.push_back(e.path());
        } else if (e.is_directory()) {
          deeper += files_below(e.path());
        }
      }
      std::sort(files.begin(), files.end());
      for (auto& f : files) samples_.push_back({f, int(c), classes[c].filename().string()});
    }
    if (top || deeper) {
      context().log().warn("ignored " + std::to_string(top) + " file(s) at the top of '" +
                           dir_.string() + "' and " + std::to_string(deeper) +
                           " in folders below the class folders (samples are the files of "
                           "dir/<class>/)");
    }
    if (samples_.empty()) {
      throw kestrel::Error(kestrel::ErrorCode::kIo,
                           "dir '" + dir_.string() + "' has no class subfolder with files in it");
    }
    begin_pass();
  }
  void process(kestrel::Context& ctx) override {
    while (true) {
      if (next_ == samples_.size()) {
        if (!loop_ || read_this_pass_ == 0) return ctx.end_of_stream();
        begin_pass();
      }
      const Sample& s = samples_[order_[next_++]];
      cv::Mat m;
      {
        kestrel::vision::LibraryNoise quiet(ctx.log(), "decoding '" + s.file.string() + "'");
        m = cv::imread(s.file.string(), gray_ ? cv::IMREAD_GRAYSCALE : cv::IMREAD_COLOR);
      }
      if (m.empty()) {
        ++skipped_;
        ctx.metric("skipped", skipped_);
        ctx.log().warn("skipped '" + s.file.string() + "' (not a readable image)");
        continue;
      }
      ++read_this_pass_;
      ctx.emit("image", kestrel::Image{m, gray_ ? "mono8" : "bgr8"});
      ctx.emit("label", kestrel::vision::Label{s.label, s.name});
      return;
    }
  }

 private:
  static bool hidden(const fs::path& p) { return p.filename().string()[0] == '.'; }
  static std::int64_t files_below(const fs::path& dir) {
    std::int64_t n = 0;
    std::error_code ec;
    for (fs::recursive_directory_iterator it(dir, ec), end; !ec && it != end; it.increment(ec)) {
      if (hidden(it->path())) {
        it.disable_recursion_pending();
      } else if (it->is_regular_file(ec)) {
        ++n;
      }
    }
    return n;
  }
  struct Sample {
    fs::path file;
    int label;
    std::string name;
  };
  void begin_pass() {
    order_.resize(samples_.size());
    for (std::size_t i = 0; i < order_.size(); ++i) order_[i] = i;
    if (shuffle_) {
      for (std::size_t i = order_.size(); i > 1; --i)
        std::swap(order_[i - 1], order_[rng_->below(i)]);
    }
    next_ = 0;
    read_this_pass_ = 0;
  }

  fs::path dir_;
  bool shuffle_ = false, loop_ = false, gray_ = false;
  std::unique_ptr<kestrel::vision::SplitMix64> rng_;
  std::vector<Sample> samples_;
  std::vector<std::size_t> order_;
  std::size_t next_ = 0, read_this_pass_ = 0;
  std::int64_t skipped_ = 0;
};

}  // namespace

KESTREL_NODE(ImageFolder, "image_folder");
