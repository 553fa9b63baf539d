#include <filesystem>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/overlay.hpp>
#include <opencv2/videoio.hpp>

namespace {

namespace fs = std::filesystem;

// Records frames to a video file, optionally with the analysis drawn on them.
class VideoWriter final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Writes frames to a video file (cv::VideoWriter; the container follows the file's\n"
        "extension, the codec `fourcc`). Frames go to <name>.part<ext> and the file is renamed\n"
        "into place when the run ends, so a crash never leaves a half-written `file`. Every\n"
        "frame must have the first frame's size. With `overlay`, the optional inputs are drawn.\n"
        "  {\"id\": \"record\", \"type\": \"video_writer\", \"inputs\": {\"image\": "
        "\"camera.image\"},\n"
        "   \"params\": {\"file\": \"../data/flight.avi\", \"fps\": 30}}");
    s.input<kestrel::Image>("image");
    kestrel::vision::declare_overlay_inputs(s);
    s.param<fs::path>("file", fs::path(), "output video file");
    s.param<double>("fps", 30.0, "frame rate written in the file").range(0.1, 1000);
    s.param("fourcc", "MJPG", "codec four-character code");
    s.param<bool>("overlay", false, "draw the overlay inputs");
  }
  void configure(const kestrel::Params& p) override {
    file_ = p.get<fs::path>("file");
    fps_ = p.get<double>("fps");
    fourcc_ = p.get<std::string>("fourcc");
    overlay_ = p.get<bool>("overlay");
    if (file_.empty()) throw kestrel::Error(kestrel::ErrorCode::kParam, "file is required");
    if (fourcc_.size() != 4) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           "fourcc '" + fourcc_ + "' is not 4 characters");
    }
    part_ = file_.parent_path() / (file_.stem().string() + ".part" + file_.extension().string());
  }
  void process(kestrel::Context& ctx) override {
    auto image = ctx.input<kestrel::Image>("image");
    cv::Mat frame = overlay_ ? kestrel::vision::draw_overlay(
                                   *image, kestrel::vision::read_overlay_inputs(ctx).overlay)
                             : image->mat;
    if (!writer_.isOpened()) {
      std::error_code ec;
      if (file_.has_parent_path()) fs::create_directories(file_.parent_path(), ec);
      size_ = frame.size();
      color_ = frame.channels() == 3;
      int code = cv::VideoWriter::fourcc(fourcc_[0], fourcc_[1], fourcc_[2], fourcc_[3]);
      if (!writer_.open(part_.string(), code, fps_, size_, color_)) {
        throw kestrel::Error(kestrel::ErrorCode::kIo,
                             "cannot open '" + file_.string() + "' for writing with " + fourcc_);
      }
    }
    if (frame.size() != size_ || (frame.channels() == 3) != color_) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           "frame " + std::to_string(frames_) + " is " +
                               std::to_string(frame.cols) + "x" + std::to_string(frame.rows) +
                               ", the video is " + std::to_string(size_.width) + "x" +
                               std::to_string(size_.height));
    }
    writer_.write(frame);
    ctx.metric("frames", ++frames_);
  }
  void stop() override {
    if (!writer_.isOpened()) return;
    writer_.release();
    std::error_code ec;
    fs::rename(part_, file_, ec);
    if (ec)
      throw kestrel::Error(kestrel::ErrorCode::kIo,
                           "cannot move the video into '" + file_.string() + "'");
  }

 private:
  fs::path file_, part_;
  double fps_ = 30;
  std::string fourcc_;
  bool overlay_ = false, color_ = true;
  cv::Size size_;
  cv::VideoWriter writer_;
  std::int64_t frames_ = 0;
};

}  // namespace

KESTREL_NODE(VideoWriter, "video_writer");
