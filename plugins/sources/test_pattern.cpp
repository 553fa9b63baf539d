#include <kestrel/plugin.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// A synthetic camera for graphs that need frames without a device: a diagonal gradient that
// shifts by `speed` pixels per frame, or a checkerboard, deterministic frame by frame.
class TestPattern final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Synthetic frames: pixel (x, y) of frame n is (x + y + speed * n) mod 256 (gradient),\n"
        "or 8x8 squares that swap every frame (checker), or frame 0 of the gradient every time\n"
        "(still: one shared frame, no work a tick, for measuring what carries frames).\n"
        "Ends after `count` frames (0: never).\n"
        "  {\"id\": \"camera\", \"type\": \"test_pattern\",\n"
        "   \"params\": {\"width\": 176, \"height\": 144, \"count\": 100}}");
    s.output<kestrel::Image>("image")
        .encodings_from([](const kestrel::Params& p) {
          return std::vector<std::string>{p.get<std::string>("encoding")};
        })
        .size_from([](const kestrel::Params& p) {
          return std::pair(p.get<int>("width"), p.get<int>("height"));
        })
        .doc("width x height, mono8 or bgr8 as `encoding` says");
    s.param<int>("width", 640, "frame width in pixels").range(1, 8192);
    s.param<int>("height", 480, "frame height in pixels").range(1, 8192);
    s.param<std::int64_t>("count", 0, "frames before end of stream; 0: endless").range(0, 1e12);
    s.param("pattern", "gradient", "what to draw").choices({"gradient", "checker", "still"});
    s.param("encoding", "mono8", "pixel format").choices({"mono8", "bgr8"});
    s.param<int>("speed", 1, "gradient shift per frame in pixels").range(0, 255);
  }
  void configure(const kestrel::Params& p) override {
    size_ = cv::Size(p.get<int>("width"), p.get<int>("height"));
    count_ = p.get<std::int64_t>("count");
    checker_ = p.get<std::string>("pattern") == "checker";
    still_ = p.get<std::string>("pattern") == "still";
    encoding_ = p.get<std::string>("encoding");
    speed_ = p.get<int>("speed");
  }
  void start() override {
    // One base gradient, shifted per frame by adding a constant: no per-pixel loop in process.
    base_.create(size_, CV_8UC1);
    for (int y = 0; y < size_.height; ++y) {
      auto* row = base_.ptr<std::uint8_t>(y);
      for (int x = 0; x < size_.width; ++x) {
        row[x] = checker_ ? std::uint8_t(((x / 8 + y / 8) % 2) * 255) : std::uint8_t((x + y) % 256);
      }
    }
  }
  void process(kestrel::Context& ctx) override {
    auto n = static_cast<std::int64_t>(ctx.header().seq);
    if (count_ > 0 && n >= count_) return ctx.end_of_stream();
    if (still_) {
      if (!frame0_) {
        auto f = std::make_shared<kestrel::Image>();
        f->encoding = encoding_;
        if (encoding_ == "bgr8") {
          cv::cvtColor(base_, f->mat, cv::COLOR_GRAY2BGR);
        } else {
          base_.copyTo(f->mat);
        }
        frame0_ = std::move(f);
      }
      return ctx.emit("image", frame0_);
    }
    // Into the port's pooled image (and this node's buffers): a steady stream allocates
    // nothing.
    auto out = ctx.reuse<kestrel::Image>("image");
    const bool bgr = encoding_ == "bgr8";
    cv::Mat& frame = bgr ? gray_ : out->mat;
    if (checker_) {
      if (n % 2) {
        cv::subtract(cv::Scalar(255), base_, frame);
      } else {
        base_.copyTo(frame);
      }
    } else {
      // uint8 wraps modulo 256 only through a wider type: shift in 16 bits, then mask.
      base_.convertTo(wide_, CV_16U);
      cv::add(wide_, cv::Scalar(double((speed_ * n) % 256)), wide_);
      cv::bitwise_and(wide_, cv::Scalar(255), wide_);
      wide_.convertTo(frame, CV_8U);
    }
    if (bgr) cv::cvtColor(gray_, out->mat, cv::COLOR_GRAY2BGR);
    out->encoding = encoding_;
    ctx.emit("image", std::move(out));
  }

 private:
  cv::Size size_;
  std::int64_t count_ = 0;
  bool checker_ = false, still_ = false;
  std::shared_ptr<const kestrel::Image> frame0_;
  std::string encoding_;
  int speed_ = 1;
  cv::Mat base_;
  cv::Mat wide_, gray_;  // work buffers: a source's calls never overlap
};

}  // namespace

KESTREL_NODE(TestPattern, "test_pattern");
