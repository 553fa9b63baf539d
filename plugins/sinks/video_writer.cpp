#include <sys/resource.h>
#include <sys/statvfs.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/atomic_file.hpp>
#include <kestrel/vision/library_noise.hpp>
#include <kestrel/vision/overlay.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

namespace {

namespace fs = std::filesystem;

// Records frames to a video file, optionally with the analysis drawn on them.
//
// cv::VideoWriter reports no error per frame (FFmpeg's failed writes are dropped inside
// OpenCV), so the only honest check of a full disk is the file itself: after release() it is
// demuxed again, packets counted (no decoding), and only a file that holds every frame, with a
// header that says so, is renamed into place.
class VideoWriter final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Writes frames to a video file (FFmpeg through cv::VideoWriter; the container follows\n"
        "the file's extension). codec mjpg: motion JPEG (lossy; `quality` 1-100 uses OpenCV's\n"
        "own encoder, .avi only); ffv1: lossless (.mkv or .avi), the choice for masks; h264:\n"
        "lossy and small; `fourcc` names any other FFmpeg codec. Frames go to .<name>.part<ext>\n"
        "beside `file`; when the run ends the file is read back, and only if it holds every\n"
        "frame is it renamed into place. A failed write (a full disk) fails the run; a failed\n"
        "run leaves an earlier `file` as it was. Every frame must have the first frame's size.\n"
        "With `overlay`, the optional inputs are drawn.\n"
        "  {\"id\": \"record\", \"type\": \"video_writer\", \"inputs\": {\"image\": "
        "\"camera.image\"},\n"
        "   \"params\": {\"file\": \"../data/flight.avi\", \"fps\": 30}}");
    s.input<kestrel::Image>("image")
        .encodings({"mono8", "bgr8", "rgb8"})
        .doc("8-bit, one or three channels (rgb8 is written as it is, unless overlaid)");
    kestrel::vision::declare_overlay_inputs(s);
    s.param<fs::path>("file", fs::path(), "output video file").required();
    s.param<double>("fps", 30.0, "frame rate written in the file").range(0.1, 1000);
    s.param("codec", "mjpg", "encoder").choices({"mjpg", "ffv1", "h264"});
    s.param<int>("quality", 0, "mjpg: JPEG quality (OpenCV's encoder, .avi); 0: FFmpeg's")
        .range(0, 100);
    s.param("fourcc", "", "another FFmpeg codec's four-character code; replaces codec");
    s.param<bool>("overlay", false, "draw the overlay inputs");
    // OpenCV's own MJPEG encoder is the one that takes a quality, and it writes .avi only.
    s.rule("quality applies to codec mjpg in an .avi file", {"quality", "codec", "fourcc", "file"},
           [](const kestrel::Params& p) {
             const auto fourcc = p.get<std::string>("fourcc");
             return p.get<int>("quality") == 0 ||
                    ((fourcc.empty() ? p.get<std::string>("codec") == "mjpg" : fourcc == "MJPG") &&
                     lower_extension(p.get<fs::path>("file")) == ".avi");
           });
  }
  void configure(const kestrel::Params& p) override {
    file_ = p.get<fs::path>("file");
    fps_ = p.get<double>("fps");
    codec_ = p.get<std::string>("codec");
    quality_ = p.get<int>("quality");
    fourcc_ = p.get<std::string>("fourcc");
    overlay_ = p.get<bool>("overlay");
    if (file_.empty()) throw kestrel::Error(kestrel::ErrorCode::kParam, "file is required");
    const std::string ext = lower_extension(file_);
    if (!fourcc_.empty()) {
      if (fourcc_.size() != 4) {
        throw kestrel::Error(kestrel::ErrorCode::kParam,
                             "fourcc '" + fourcc_ + "' is not 4 characters");
      }
      codec_ = fourcc_;
    } else if (codec_ == "mjpg") {
      fourcc_ = "MJPG";
    } else if (codec_ == "ffv1") {
      fourcc_ = "FFV1";
    } else {  // h264: MP4 and QuickTime name it avc1
      fourcc_ = ext == ".mp4" || ext == ".mov" ? "avc1" : "H264";
    }
    part_ = kestrel::vision::part_path(file_);
  }
  void process(kestrel::Context& ctx) override {
    auto image = ctx.input<kestrel::Image>("image");
    cv::Mat frame = overlay_ ? kestrel::vision::draw_overlay(
                                   *image, kestrel::vision::read_overlay_inputs(ctx).overlay)
                             : image->mat;
    if (!writer_.isOpened()) open(ctx, frame);
    if (frame.size() != size_ || (frame.channels() == 3) != color_) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           "frame " + std::to_string(frames_) + " is " +
                               std::to_string(frame.cols) + "x" + std::to_string(frame.rows) +
                               ", the video is " + std::to_string(size_.width) + "x" +
                               std::to_string(size_.height));
    }
    if (gray_to_bgr_) cv::cvtColor(frame, frame, cv::COLOR_GRAY2BGR);
    writer_.write(frame);
    ctx.metric("frames", ++frames_);
  }
  void stop() override {
    if (!writer_.isOpened()) return;  // no frame came: an earlier file stays
    {
      kestrel::vision::LibraryNoise quiet(context().log(), "closing '" + part_.string() + "'");
      writer_.release();
    }
    if (context().run_failed()) {
      std::error_code ec;
      fs::remove(part_, ec);
      kestrel::vision::log_discarded(context().log(), file_);
      return;
    }
    std::string wrong = check_written();
    if (!wrong.empty()) {
      wrong += likely_cause(part_.parent_path());  // while the part file is there to measure
      std::error_code ec;
      fs::remove(part_, ec);
      throw kestrel::Error(kestrel::ErrorCode::kIo,
                           "cannot write '" + file_.string() + "': " + wrong);
    }
    kestrel::vision::commit_part(part_, file_);
  }

 private:
  static std::string lower_extension(const fs::path& file) {
    std::string ext = file.extension().string();
    std::transform(ext.begin(), ext.end(), ext.begin(),
                   [](unsigned char c) { return char(std::tolower(c)); });
    return ext;
  }
  void open(kestrel::Context& ctx, const cv::Mat& frame) {
    std::error_code ec;
    if (file_.has_parent_path()) fs::create_directories(file_.parent_path(), ec);
    size_ = frame.size();
    color_ = frame.channels() == 3;
    // OpenCV 4.6's MJPEG encoder fails an assertion (put_bits) on gray frames at quality 90
    // and above: those are written as colour.
    gray_to_bgr_ = quality_ >= 90 && !color_;
    kestrel::vision::LibraryNoise quiet(ctx.log(), "opening '" + part_.string() + "'");
    bool ok;
    if (quality_ > 0) {
      ok = writer_.open(part_.string(), cv::CAP_OPENCV_MJPEG,
                        cv::VideoWriter::fourcc('M', 'J', 'P', 'G'), fps_, size_,
                        color_ || gray_to_bgr_) &&
           writer_.set(cv::VIDEOWRITER_PROP_QUALITY, quality_);
    } else {
      int code = cv::VideoWriter::fourcc(fourcc_[0], fourcc_[1], fourcc_[2], fourcc_[3]);
      ok = writer_.open(part_.string(), cv::CAP_FFMPEG, code, fps_, size_, color_);
    }
    if (!ok) {
      writer_.release();
      std::error_code ec;
      fs::remove(part_, ec);
      throw kestrel::Error(kestrel::ErrorCode::kIo, "cannot open '" + file_.string() +
                                                        "' for writing with codec " + codec_ +
                                                        " (FFmpeg cannot write it there?)");
    }
  }
  // What is wrong with the written part file, or "" when it holds every frame.
  std::string check_written() const {
    kestrel::vision::LibraryNoise quiet(context().log(), "reading back '" + part_.string() + "'");
    cv::VideoCapture back(part_.string(), cv::CAP_FFMPEG, {cv::CAP_PROP_FORMAT, -1});
    if (!back.isOpened()) return "the written file cannot be read back";
    auto header = std::int64_t(back.get(cv::CAP_PROP_FRAME_COUNT));
    std::int64_t packets = 0;
    while (back.grab()) ++packets;
    if (packets != frames_) {
      return "the file holds " + std::to_string(packets) + " of the " + std::to_string(frames_) +
             " frames written";
    }
    if (header != frames_) {
      return "the file's header or index was not completed (it counts " + std::to_string(header) +
             " of " + std::to_string(frames_) + " frames)";
    }
    return "";
  }
  // OpenCV hides the failed write's errno; name the likely one where the evidence says so.
  std::string likely_cause(const fs::path& dir) const {
    std::error_code ec;
    auto size = fs::file_size(part_, ec);
    rlimit r{};
    if (!ec && getrlimit(RLIMIT_FSIZE, &r) == 0 && r.rlim_cur != RLIM_INFINITY &&
        size >= r.rlim_cur) {
      return std::string(" (") + std::strerror(EFBIG) + ": the file size limit is " +
             std::to_string(r.rlim_cur) + " bytes)";
    }
    struct statvfs v {};
    if (statvfs(dir.empty() ? "." : dir.c_str(), &v) == 0 &&
        double(v.f_bavail) * double(v.f_frsize) < 1e6) {
      return std::string(" (") + std::strerror(ENOSPC) + ": " +
             std::to_string(std::uint64_t(v.f_bavail) * v.f_frsize) + " bytes free)";
    }
    return "";
  }

  fs::path file_, part_;
  double fps_ = 30;
  std::string codec_, fourcc_;
  int quality_ = 0;
  bool overlay_ = false, color_ = true, gray_to_bgr_ = false;
  cv::Size size_;
  cv::VideoWriter writer_;
  std::int64_t frames_ = 0;
};

}  // namespace

KESTREL_NODE(VideoWriter, "video_writer");
