#include <kestrel/plugin.hpp>
#include <optional>

#include "cap_frames.hpp"

namespace {

// Benchmark-only source: renders `distinct` synthetic_floor frames in start() and replays them
// from memory, so a timed run measures the pipeline behind it and not the rendering; or, with
// `render`, renders each frame in process() as the synthetic_floor camera does, for the runs
// that set a camera thread beside the detector's.
class BenchReplay final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc("Replays pre-rendered cap frames (benchmarks only).");
    s.output<kestrel::Image>("image");
    s.param<int>("count", 300, "frames").range(1, 100000);
    s.param<int>("distinct", 100, "frames rendered, replayed in turn").range(1, 10000);
    s.param<bool>("render", false, "render each frame when it is due instead of replaying");
  }
  void configure(const kestrel::Params& p) override {
    count_ = p.get<int>("count");
    distinct_ = p.get<int>("distinct");
    render_ = p.get<bool>("render");
  }
  void start() override {
    if (render_)
      camera_.emplace();
    else
      frames_ = render_cap_frames(distinct_);
  }
  void process(kestrel::Context& ctx) override {
    auto n = ctx.header().seq;
    if (n >= std::uint64_t(count_)) return ctx.end_of_stream();
    ctx.emit("image",
             kestrel::Image{camera_ ? camera_->next() : frames_[n % frames_.size()], "bgr8"});
  }

 private:
  int count_ = 300, distinct_ = 100;
  bool render_ = false;
  std::vector<cv::Mat> frames_;
  std::optional<CapFrames> camera_;
};

}  // namespace

KESTREL_NODE(BenchReplay, "bench_replay");
