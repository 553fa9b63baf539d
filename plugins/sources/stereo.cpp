#include <glob.h>

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/library_noise.hpp>
#include <kestrel/vision/stereo.hpp>
#include <kestrel/vision/stereo_calibration.hpp>
#include <map>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>
#include <optional>
#include <set>
#include <string>
#include <vector>

namespace {

namespace fs = std::filesystem;

std::string text(cv::Size s) { return std::to_string(s.width) + "x" + std::to_string(s.height); }

// A path param that names images: a glob pattern (any of * ? [), a folder, or a video file.
enum class Kind { kPattern, kFolder, kVideo };

Kind kind_of(const fs::path& p, const char* param) {
  if (p.string().find_first_of("*?[") != std::string::npos) {
    fs::path dir = p.parent_path();
    std::error_code ec;
    if (!dir.empty() && !fs::is_directory(dir, ec)) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, std::string(param) + " '" + p.string() +
                                                           "': the folder '" + dir.string() +
                                                           "' of the pattern does not exist");
    }
    return Kind::kPattern;
  }
  std::error_code ec;
  if (fs::is_directory(p, ec)) return Kind::kFolder;
  if (fs::is_regular_file(p, ec)) return Kind::kVideo;
  throw kestrel::Error(kestrel::ErrorCode::kParam,
                       std::string(param) + " '" + p.string() +
                           "' does not exist (a folder, a glob pattern or a video file)");
}

bool is_image_file(const fs::path& p) {
  static const std::set<std::string> kExtensions = {
      ".png", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".pnm", ".pbm", ".tif", ".tiff", ".webp"};
  std::string e = p.extension().string();
  std::transform(e.begin(), e.end(), e.begin(), [](unsigned char c) { return std::tolower(c); });
  return kExtensions.count(e) > 0;
}

// The images a folder (its image files, by extension, not hidden) or a pattern (what it
// matches) names, sorted by name.
std::vector<fs::path> list_images(const fs::path& spec, Kind kind, const char* param) {
  std::vector<fs::path> files;
  std::error_code ec;
  if (kind == Kind::kPattern) {
    glob_t g{};
    if (::glob(spec.c_str(), 0, nullptr, &g) == 0) {
      for (std::size_t i = 0; i < g.gl_pathc; ++i) {
        if (fs::is_regular_file(g.gl_pathv[i], ec)) files.emplace_back(g.gl_pathv[i]);
      }
    }
    ::globfree(&g);
  } else {
    for (const auto& e : fs::directory_iterator(spec, ec)) {
      const fs::path& f = e.path();
      if (f.filename().string()[0] != '.' && e.is_regular_file(ec) && is_image_file(f)) {
        files.push_back(f);
      }
    }
  }
  std::sort(files.begin(), files.end());
  if (files.empty()) {
    throw kestrel::Error(kestrel::ErrorCode::kIo,
                         std::string(param) + " '" + spec.string() +
                             (kind == Kind::kPattern ? "' matches no file"
                                                     : "' holds no image file (png, jpg, ...)"));
  }
  return files;
}

// A file's name without the side it is of ("left", "right", any case): the names of a pair
// then agree (left/0001.png and right/0001.png, img_left_3.png and img_right_3.png).
std::string pair_key(const fs::path& p) {
  std::string name = p.filename().string(), lower = name;
  std::transform(lower.begin(), lower.end(), lower.begin(),
                 [](unsigned char c) { return std::tolower(c); });
  for (const char* side : {"left", "right"}) {
    if (auto at = lower.find(side); at != std::string::npos) {
      return name.erase(at, std::char_traits<char>::length(side));
    }
  }
  return name;
}

// Thesis ch. 3: the stereo camera. Pairs from files or cameras, rectified with the rig's
// calibration so that a disparity along a row gives depth.
class Stereo final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Reads a stereo pair per tick and rectifies it with the rig's calibration.\n"
        "The calibration file (kestrel/vision/stereo_calibration.hpp) is what\n"
        "stereo_calibrate writes; rectified, the rows of the two images correspond, and\n"
        "`camera` says what a disparity means (depth = focal_px baseline_m / disparity).\n"
        "Pairs from two image folders or glob patterns (`left`, `right`: image files sorted\n"
        "by name, paired in order; where the names agree once 'left'/'right' is dropped from\n"
        "them, each image must have its partner), two video files (`left`, `right`), or two\n"
        "cameras (`left_device`, `right_device`); with `side_by_side`, one stream (`left` or\n"
        "`left_device`) whose frames hold both views side by side (ZED). The images must have\n"
        "the calibration's size. `rectify` false passes them through as they are (for\n"
        "stereo_calibrate); `camera` then holds K1's focal length and principal point and\n"
        "|T| (all zero without a calibration). Ends after the last pair, or starts again\n"
        "with `loop` (files).\n"
        "  {\"id\": \"rig\", \"type\": \"stereo\",\n"
        "   \"params\": {\"left\": \"../data/stereo/left\", \"right\": \"../data/stereo/right\",\n"
        "              \"calibration\": \"../data/stereo/rig.yml\"}}");
    auto image = [](kestrel::PortSpec& p) -> kestrel::PortSpec& {
      return p
          .encodings_from([](const kestrel::Params& p) {
            return std::vector<std::string>{p.get<std::string>("encoding")};
          })
          .size_from([](const kestrel::Params& p) {  // the calibration's, read at validate
            auto file = p.get<fs::path>("calibration");
            if (file.empty()) return std::pair(0, 0);
            cv::Size size = kestrel::vision::load_stereo_calibration(file).image_size;
            return std::pair(size.width, size.height);
          });
    };
    image(s.output<kestrel::Image>("left"))
        .doc("the left view, rectified unless `rectify` is false; as `encoding` says");
    image(s.output<kestrel::Image>("right")).doc("the right view, the same way");
    s.output<kestrel::vision::StereoCamera>("camera").doc(
        "the rectified pair's focal length, principal point and baseline");
    s.param<fs::path>("left", fs::path(), "left images: a folder, a glob pattern or a video file");
    s.param<fs::path>("right", fs::path(), "right images, the same kind as `left`");
    s.param<int>("left_device", -1, "left camera index (V4L2), -1: none").range(-1, 64);
    s.param<int>("right_device", -1, "right camera index (V4L2), -1: none").range(-1, 64);
    s.param<bool>("side_by_side", false,
                  "one stream (left or left_device), each frame the left view beside the right");
    s.param<fs::path>("calibration", fs::path(), "stereo calibration file (stereo_calibrate's)")
        .existing_file();
    s.param<bool>("rectify", true, "rectify the pair; false: pass it through as read");
    s.param<double>("alpha", 0.0,
                    "stereoRectify's scaling: 0 only valid pixels, 1 all pixels, -1 OpenCV's")
        .range(-1, 1);
    s.param("encoding", "bgr8", "pixel format emitted").choices({"bgr8", "mono8"});
    s.param<bool>("loop", false, "files: start again after the last pair");
    s.rule("exactly one of left and left_device is set", {"left", "left_device"},
           [](const kestrel::Params& p) {
             return p.get<fs::path>("left").empty() != (p.get<int>("left_device") < 0);
           });
    s.rule(
        "the right input is of the left one's kind (right with left, right_device with "
        "left_device), and neither is set with side_by_side",
        {"right", "right_device", "side_by_side", "left", "left_device"},
        [](const kestrel::Params& p) {
          const bool right = !p.get<fs::path>("right").empty();
          const bool right_device = p.get<int>("right_device") >= 0;
          if (p.get<bool>("side_by_side")) return !right && !right_device;
          return p.get<fs::path>("left").empty() ? right_device && !right : right && !right_device;
        });
    s.rule("rectify needs a calibration file", {"rectify", "calibration"},
           [](const kestrel::Params& p) {
             return !p.get<bool>("rectify") || !p.get<fs::path>("calibration").empty();
           });
  }

  void configure(const kestrel::Params& p) override {
    left_ = p.get<fs::path>("left");
    right_ = p.get<fs::path>("right");
    left_device_ = p.get<int>("left_device");
    right_device_ = p.get<int>("right_device");
    side_by_side_ = p.get<bool>("side_by_side");
    calibration_ = p.get<fs::path>("calibration");
    rectify_ = p.get<bool>("rectify");
    alpha_ = p.get<double>("alpha");
    mono_ = p.get<std::string>("encoding") == "mono8";
    loop_ = p.get<bool>("loop");
    // What the rules say, for a node made without a graph's checks.
    if (left_.empty() == (left_device_ < 0)) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           "exactly one of left and left_device is set");
    }
    if (rectify_ && calibration_.empty()) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           "rectify needs a calibration file (or rectify false)");
    }
    // A bad file fails at validate, naming the file and its key; the maps wait for start.
    if (!calibration_.empty()) calib_ = kestrel::vision::load_stereo_calibration(calibration_);
    if (!left_.empty()) {
      kind_ = kind_of(left_, "left");
      if (!side_by_side_) {
        if (right_.empty()) {
          throw kestrel::Error(kestrel::ErrorCode::kParam, "right is needed with left");
        }
        Kind right_kind = kind_of(right_, "right");
        if ((kind_ == Kind::kVideo) != (right_kind == Kind::kVideo)) {
          throw kestrel::Error(kestrel::ErrorCode::kParam,
                               "left '" + left_.string() + "' and right '" + right_.string() +
                                   "' are not the same kind: two image folders or patterns, "
                                   "or two video files");
        }
      }
    } else if (!side_by_side_ && right_device_ < 0) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, "right_device is needed with left_device");
    }
  }

  void start() override {
    if (rectify_) {
      rect_ = kestrel::vision::rectify(*calib_, cv::Size(), alpha_);
      camera_ = rect_.camera;
    } else if (calib_) {
      const cv::Matx33d k(calib_->K1);
      camera_.focal_px = k(0, 0);
      camera_.principal = {k(0, 2), k(1, 2)};
      camera_.baseline_m = calib_->baseline_m();
      camera_.size = calib_->image_size;
    }
    if (left_device_ >= 0 || kind_ == Kind::kVideo) {
      open_streams();
    } else {
      list_pairs();
      // The first pair now: a wrong size or a missing file fails before the first tick.
      read_files(0, first_left_, first_right_);
      check_pair(first_left_, first_right_);
      have_first_ = true;
    }
  }

  void process(kestrel::Context& ctx) override {
    cv::Mat left, right;
    if (have_first_) {
      left = first_left_;
      right = first_right_;
      first_left_.release();
      first_right_.release();
      have_first_ = false;
    } else if (!next_pair(left, right)) {
      return ctx.end_of_stream();
    }
    if (pairs_ > 0 || !files()) check_pair(left, right);
    ++pairs_;
    ++index_;
    const cv::Mat& l = encoded(left, convert_left_);
    const cv::Mat& r = encoded(right, convert_right_);
    auto out_left = ctx.reuse<kestrel::Image>("left");
    auto out_right = ctx.reuse<kestrel::Image>("right");
    if (rectify_) {
      rect_.apply(l, r, out_left->mat, out_right->mat);
    } else {
      l.copyTo(out_left->mat);
      r.copyTo(out_right->mat);
    }
    out_left->encoding = out_right->encoding = mono_ ? "mono8" : "bgr8";
    ctx.emit("left", std::move(out_left));
    ctx.emit("right", std::move(out_right));
    if (camera_.size.empty()) camera_.size = l.size();
    ctx.emit("camera", camera_);
  }

  void stop() override {
    left_cap_.release();
    right_cap_.release();
  }

 private:
  bool files() const { return left_device_ < 0 && kind_ != Kind::kVideo; }
  std::string pair_name() const { return "pair " + std::to_string(pairs_); }

  // The files of both sides, and whether each has its partner.
  void list_pairs() {
    left_files_ = list_images(left_, kind_, "left");
    if (side_by_side_) return;
    right_files_ = list_images(right_, kind_of(right_, "right"), "right");
    const std::string counts = "left '" + left_.string() + "' has " +
                               std::to_string(left_files_.size()) + " images, right '" +
                               right_.string() + "' has " + std::to_string(right_files_.size());
    // Names that agree but for the side: every image needs the one of the same name.
    std::set<std::string> left_keys, right_keys;
    for (const auto& f : left_files_) left_keys.insert(pair_key(f));
    for (const auto& f : right_files_) right_keys.insert(pair_key(f));
    const bool named = std::any_of(left_keys.begin(), left_keys.end(),
                                   [&](const std::string& k) { return right_keys.count(k); });
    if (named) {
      for (const auto& f : left_files_) {
        if (!right_keys.count(pair_key(f))) {
          throw kestrel::Error(
              kestrel::ErrorCode::kIo,
              "left image '" + f.string() + "' has no right partner (" + counts + ")");
        }
      }
      for (const auto& f : right_files_) {
        if (!left_keys.count(pair_key(f))) {
          throw kestrel::Error(
              kestrel::ErrorCode::kIo,
              "right image '" + f.string() + "' has no left partner (" + counts + ")");
        }
      }
      // Each left image with the right one of its name, whatever order the names sort in.
      std::map<std::string, fs::path> by_key;
      for (const auto& f : right_files_) by_key.emplace(pair_key(f), f);
      if (by_key.size() == left_files_.size()) {
        right_files_.clear();
        for (const auto& f : left_files_) right_files_.push_back(by_key.at(pair_key(f)));
      }
    }
    // Names that do not agree: paired in order, so only the counts can be checked.
    if (left_files_.size() != right_files_.size()) {
      const bool more_left = left_files_.size() > right_files_.size();
      const fs::path& extra =
          more_left ? left_files_[right_files_.size()] : right_files_[left_files_.size()];
      throw kestrel::Error(kestrel::ErrorCode::kIo, counts + ": '" + extra.string() + "' has no " +
                                                        (more_left ? "right" : "left") +
                                                        " partner");
    }
  }

  void read_files(std::size_t i, cv::Mat& left, cv::Mat& right) {
    left = read_image(left_files_[i]);
    if (!side_by_side_) right = read_image(right_files_[i]);
    if (side_by_side_) split(left, right, left_files_[i].string());
  }
  cv::Mat read_image(const fs::path& file) {
    cv::Mat m;
    {
      kestrel::vision::LibraryNoise quiet(context().log(), "decoding '" + file.string() + "'");
      m = cv::imread(file.string(), mono_ ? cv::IMREAD_GRAYSCALE : cv::IMREAD_COLOR);
    }
    if (m.empty()) {
      throw kestrel::Error(kestrel::ErrorCode::kIo, pair_name() + ": cannot read '" +
                                                        file.string() + "' (not a readable image)");
    }
    return m;
  }
  // A side-by-side frame's halves (views into it).
  void split(cv::Mat& frame, cv::Mat& right, const std::string& what) const {
    if (frame.cols % 2) {
      throw kestrel::Error(kestrel::ErrorCode::kIo, pair_name() + ": '" + what + "' is " +
                                                        text(frame.size()) +
                                                        ": side_by_side needs an even width");
    }
    const int half = frame.cols / 2;
    right = frame.colRange(half, frame.cols);
    frame = frame.colRange(0, half);
  }

  // The next pair, or false at the end of the files.
  bool next_pair(cv::Mat& left, cv::Mat& right) {
    if (files()) {
      if (index_ == left_files_.size()) {
        if (!loop_) return false;
        index_ = 0;
      }
      read_files(index_, left, right);
      return true;
    }
    if (!grab_pair()) {
      if (left_device_ >= 0) {
        throw kestrel::Error(kestrel::ErrorCode::kIo, what_ + " stopped delivering frames after " +
                                                          std::to_string(pairs_) +
                                                          " pairs (disconnected?)");
      }
      if (pairs_ == 0) {
        throw kestrel::Error(kestrel::ErrorCode::kIo, what_ + ": no decodable frame");
      }
      if (!loop_) return false;
      open_streams();
      if (!grab_pair()) {
        throw kestrel::Error(kestrel::ErrorCode::kIo, "cannot reopen " + what_ + " to loop");
      }
    }
    left = left_frame_;
    right = right_frame_;
    if (side_by_side_) split(left, right, what_);
    return true;
  }
  // Both grabbed before either is decoded: the two exposures as close in time as two
  // unsynchronised cameras allow.
  bool grab_pair() {
    if (!left_cap_.grab() || (!side_by_side_ && !right_cap_.grab())) return false;
    if (!left_cap_.retrieve(left_frame_) || left_frame_.empty()) return false;
    return side_by_side_ || (right_cap_.retrieve(right_frame_) && !right_frame_.empty());
  }

  void open_streams() {
    auto open = [&](cv::VideoCapture& cap, const fs::path& file, int device) {
      const std::string what =
          device >= 0 ? "device " + std::to_string(device) : "file '" + file.string() + "'";
      kestrel::vision::LibraryNoise quiet(context().log(), "opening " + what);
      if (device >= 0) {
        cap.open(device, cv::CAP_ANY);
      } else {
        // The file readers only, as the video node opens files.
        for (int api : {cv::CAP_FFMPEG, cv::CAP_GSTREAMER, cv::CAP_IMAGES}) {
          if (cap.open(file.string(), api)) break;
        }
      }
      if (!cap.isOpened()) throw kestrel::Error(kestrel::ErrorCode::kIo, "cannot open " + what);
      // What the stream says its frames are: a size the calibration is not for fails now.
      cv::Size size(int(cap.get(cv::CAP_PROP_FRAME_WIDTH)),
                    int(cap.get(cv::CAP_PROP_FRAME_HEIGHT)));
      if (side_by_side_) size.width /= 2;
      if (calib_ && !size.empty() && size != calib_->image_size) {
        throw kestrel::Error(kestrel::ErrorCode::kIo,
                             what + " delivers " + text(size) +
                                 (side_by_side_ ? " halves" : " frames") + ", calibration '" +
                                 calibration_.string() + "' is for " + text(calib_->image_size));
      }
      return what;
    };
    what_ = open(left_cap_, left_, left_device_);
    if (!side_by_side_) what_ += " and " + open(right_cap_, right_, right_device_);
  }

  // The two views of one size, the calibration's.
  void check_pair(const cv::Mat& left, const cv::Mat& right) const {
    std::string names;
    if (files() && !side_by_side_) {
      names = " ('" + left_files_[index_].string() + "', '" + right_files_[index_].string() + "')";
    } else if (files()) {
      names = " ('" + left_files_[index_].string() + "')";
    }
    if (left.size() != right.size()) {
      throw kestrel::Error(kestrel::ErrorCode::kIo, pair_name() + names + ": left is " +
                                                        text(left.size()) + ", right is " +
                                                        text(right.size()));
    }
    if (calib_ && left.size() != calib_->image_size) {
      throw kestrel::Error(kestrel::ErrorCode::kIo, pair_name() + names + ": the images are " +
                                                        text(left.size()) + ", calibration '" +
                                                        calibration_.string() + "' is for " +
                                                        text(calib_->image_size));
    }
  }

  // The view in the encoding emitted (video frames are bgr8, or mono8 from a gray camera).
  const cv::Mat& encoded(const cv::Mat& in, cv::Mat& buffer) const {
    if (in.channels() == (mono_ ? 1 : 3)) return in;
    cv::cvtColor(in, buffer,
                 in.channels() == 1   ? cv::COLOR_GRAY2BGR
                 : in.channels() == 4 ? (mono_ ? cv::COLOR_BGRA2GRAY : cv::COLOR_BGRA2BGR)
                                      : cv::COLOR_BGR2GRAY);
    return buffer;
  }

  fs::path left_, right_, calibration_;
  int left_device_ = -1, right_device_ = -1;
  bool side_by_side_ = false, rectify_ = true, mono_ = false, loop_ = false;
  double alpha_ = 0;
  Kind kind_ = Kind::kFolder;
  std::optional<kestrel::vision::StereoCalibration> calib_;
  kestrel::vision::Rectification rect_;
  kestrel::vision::StereoCamera camera_;

  std::vector<fs::path> left_files_, right_files_;
  std::size_t index_ = 0;  // files: the pair read next
  std::int64_t pairs_ = 0;
  cv::Mat first_left_, first_right_;
  bool have_first_ = false;
  cv::VideoCapture left_cap_, right_cap_;
  std::string what_;
  cv::Mat left_frame_, right_frame_;      // video: the capture's buffers, never emitted
  cv::Mat convert_left_, convert_right_;  // the views in the encoding emitted
};

}  // namespace

KESTREL_NODE(Stereo, "stereo");
