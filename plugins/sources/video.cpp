#include <filesystem>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/library_noise.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

namespace {

namespace fs = std::filesystem;

// Frames from cv::VideoCapture: a file, a camera device or a GStreamer pipeline.
class Video final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Reads frames from a video file, a camera device or a GStreamer pipeline string\n"
        "(exactly one of `file`, `device`, `pipeline`). End of file ends the stream (or starts\n"
        "again with `loop`); a device or pipeline that stops delivering frames ends the run\n"
        "with an error naming it. width/height, when set, are checked on every frame.\n"
        "  {\"id\": \"camera\", \"type\": \"video\",\n"
        "   \"params\": {\"file\": \"../data/flight.avi\", \"width\": 176, \"height\": 144}}");
    s.output<kestrel::Image>("image")
        .encodings_from([](const kestrel::Params& p) {
          return std::vector<std::string>{p.get<std::string>("encoding")};
        })
        .size_from([](const kestrel::Params& p) {  // a 0 (not set): any size
          return std::pair(p.get<int>("width"), p.get<int>("height"));
        })
        .doc("bgr8 or mono8 as `encoding` says; width x height where both are set");
    s.param<fs::path>("file", fs::path(), "video file").existing_file();
    s.param<int>("device", -1, "camera index (V4L2), -1: none").range(-1, 64);
    s.param("pipeline", "", "GStreamer pipeline ending in appsink");
    s.param<bool>("loop", false, "files: start again at the end");
    s.param<int>("width", 0, "expected frame width, 0: any").range(0, 16384);
    s.param<int>("height", 0, "expected frame height, 0: any").range(0, 16384);
    s.param("encoding", "bgr8", "pixel format emitted").choices({"bgr8", "mono8"});
    s.rule("exactly one of file, device and pipeline is set", {"file", "device", "pipeline"},
           [](const kestrel::Params& p) {
             return !p.get<fs::path>("file").empty() + (p.get<int>("device") >= 0) +
                        !p.get<std::string>("pipeline").empty() ==
                    1;
           });
  }
  void configure(const kestrel::Params& p) override {
    file_ = p.get<fs::path>("file");
    device_ = p.get<int>("device");
    pipeline_ = p.get<std::string>("pipeline");
    loop_ = p.get<bool>("loop");
    expected_ = {p.get<int>("width"), p.get<int>("height")};
    mono_ = p.get<std::string>("encoding") == "mono8";
    if (!file_.empty() && !fs::is_regular_file(file_)) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           "file '" + file_.string() + "' does not exist");
    }
  }
  void start() override {
    if (!file_.empty()) {
      what_ = "file '" + file_.string() + "'";
    } else if (device_ >= 0) {
      what_ = "device " + std::to_string(device_);
    } else {
      what_ = "pipeline '" + pipeline_ + "'";
    }
    open();
    if (!cap_.isOpened()) throw kestrel::Error(kestrel::ErrorCode::kIo, "cannot open " + what_);
  }
  void process(kestrel::Context& ctx) override {
    cv::Mat frame;
    if (!cap_.read(frame) || frame.empty()) {
      if (!file_.empty()) {
        if (frames_ == 0) {
          throw kestrel::Error(kestrel::ErrorCode::kIo, what_ + " holds no decodable frame");
        }
        if (!loop_) return ctx.end_of_stream();
        cap_.release();
        open();
        if (!cap_.isOpened() || !cap_.read(frame) || frame.empty()) {
          throw kestrel::Error(kestrel::ErrorCode::kIo, "cannot reopen " + what_ + " to loop");
        }
      } else {
        throw kestrel::Error(kestrel::ErrorCode::kIo, what_ + " stopped delivering frames after " +
                                                          std::to_string(frames_) +
                                                          " (disconnected?)");
      }
    }
    if ((expected_.width && frame.cols != expected_.width) ||
        (expected_.height && frame.rows != expected_.height)) {
      throw kestrel::Error(kestrel::ErrorCode::kIo, what_ + ": frame " + std::to_string(frames_) +
                                                        " is " + std::to_string(frame.cols) + "x" +
                                                        std::to_string(frame.rows) + ", expected " +
                                                        expected_text());
    }
    ++frames_;
    if (frame.channels() == 1 && !mono_) cv::cvtColor(frame, frame, cv::COLOR_GRAY2BGR);
    if (frame.channels() == 3 && mono_) cv::cvtColor(frame, frame, cv::COLOR_BGR2GRAY);
    ctx.emit("image", kestrel::Image{frame, mono_ ? "mono8" : "bgr8"});
  }
  void stop() override { cap_.release(); }

 private:
  // Backends print to stderr while they probe (GStreamer, FFmpeg, OpenCV's image sequence
  // reader): that goes to the log at debug; Kestrel's own "cannot open" stays.
  void open() {
    kestrel::vision::LibraryNoise quiet(context().log(), "opening " + what_);
    if (!file_.empty()) {
      // The file readers only: CAP_ANY also probes camera backends, which enumerate USB
      // devices (libdc1394) and leak doing so, for a file none of them can read.
      for (int api : {cv::CAP_FFMPEG, cv::CAP_GSTREAMER, cv::CAP_IMAGES}) {
        if (cap_.open(file_.string(), api)) break;
      }
    } else if (device_ >= 0) {
      cap_.open(device_, cv::CAP_ANY);
    } else {
      cap_.open(pipeline_, cv::CAP_GSTREAMER);
    }
  }
  // width/height 0 is "any": say only what is checked.
  std::string expected_text() const {
    if (expected_.width && expected_.height) {
      return std::to_string(expected_.width) + "x" + std::to_string(expected_.height);
    }
    return expected_.width ? "width " + std::to_string(expected_.width)
                           : "height " + std::to_string(expected_.height);
  }

  fs::path file_;
  int device_ = -1;
  std::string pipeline_, what_;
  bool loop_ = false, mono_ = false;
  cv::Size expected_;
  cv::VideoCapture cap_;
  std::int64_t frames_ = 0;
};

}  // namespace

KESTREL_NODE(Video, "video");
