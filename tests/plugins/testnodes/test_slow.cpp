#include <time.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <kestrel/plugin.hpp>
#include <opencv2/core.hpp>
#include <thread>

namespace {

class TestSlow final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test slow node: sleeps or busy-waits `micros` per frame, then forwards it; and\n"
        "`start_micros` in start(), `stop_micros` in stop(). Busy means that much CPU time\n"
        "(so that a loaded machine does not change the CPU time the node uses); parallel\n"
        "burns it in `stripes` stripes of one cv::parallel_for_, each allocating and\n"
        "freeing `stripe_bytes`. Metrics (at stop): queued_max and queued_last, the most\n"
        "and the last Context::queued() its calls saw.\n"
        "  {\"id\": \"slow\", \"type\": \"test_slow\", \"inputs\": {\"image\": \"src.image\"},\n"
        "   \"params\": {\"micros\": 1000}}");
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("image");
    s.param<int>("micros", 1000, "time per frame in microseconds").range(0, 10000000);
    s.param("mode", "sleep", "sleep (no CPU), busy (burns CPU) or parallel (burns it on OpenCV's threads)")
        .choices({"sleep", "busy", "parallel"});
    s.param<int>("stripes", 8, "parallel: stripes of the cv::parallel_for_ a frame").range(1, 1024);
    s.param<int>("stripe_bytes", 0, "parallel: bytes each stripe allocates and frees")
        .range(0, 1 << 24);
    s.param<int>("start_micros", 0, "time in start()").range(0, 10000000);
    s.param<int>("stop_micros", 0, "time in stop()").range(0, 10000000);
    s.param<int>("configure_ms", 0,
                 "sleep this long in configure, after printing 'test_slow: configuring' to "
                 "stderr (a graph slow to load, for signal tests)")
        .range(0, 600000);
  }
  void configure(const kestrel::Params& p) override {
    micros_ = std::chrono::microseconds(p.get<int>("micros"));
    start_ = std::chrono::microseconds(p.get<int>("start_micros"));
    stop_ = std::chrono::microseconds(p.get<int>("stop_micros"));
    parallel_ = p.get<std::string>("mode") == "parallel";
    busy_ = p.get<std::string>("mode") == "busy" || parallel_;
    stripes_ = p.get<int>("stripes");
    stripe_bytes_ = static_cast<std::size_t>(p.get<int>("stripe_bytes"));
    if (int ms = p.get<int>("configure_ms")) {
      std::fprintf(stderr, "test_slow: configuring\n");
      std::this_thread::sleep_for(std::chrono::milliseconds(ms));
    }
  }
  void start() override { burn(start_); }
  void process(kestrel::Context& ctx) override {
    queued_max_ = std::max(queued_max_, ctx.queued());
    queued_last_ = ctx.queued();
    burn(micros_);
    ctx.forward("image", "image");
  }
  void stop() override {
    spend(stop_, true);
    context().metric("queued_max", queued_max_);
    context().metric("queued_last", queued_last_);
  }

 private:
  void burn(std::chrono::microseconds t) const {
    if (parallel_) {
      const auto each = t / stripes_;
      cv::parallel_for_(
          cv::Range(0, stripes_),
          [&](const cv::Range& r) {
            for (int i = r.start; i < r.end; ++i) {
              if (stripe_bytes_ > 0) {  // touched, so that the pair is not elided
                auto* b = static_cast<volatile char*>(std::malloc(stripe_bytes_));
                b[0] = 1;
                std::free(const_cast<char*>(b));
              }
              spend(each, true);
            }
          },
          stripes_);
    } else {
      spend(t, true);
    }
  }
  static std::int64_t thread_cpu_ns() {
    timespec ts{};
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    return std::int64_t(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
  }
  void spend(std::chrono::microseconds t, bool cpu_time) const {
    if (t.count() == 0) return;
    if (busy_ && cpu_time) {
      const std::int64_t until = thread_cpu_ns() + t.count() * 1000;
      while (thread_cpu_ns() < until) {
      }
    } else if (busy_) {
      auto until = std::chrono::steady_clock::now() + t;
      while (std::chrono::steady_clock::now() < until) {
      }
    } else {
      std::this_thread::sleep_for(t);
    }
  }

  std::chrono::microseconds micros_{0}, start_{0}, stop_{0};
  bool busy_ = false, parallel_ = false;
  int stripes_ = 8;
  std::size_t stripe_bytes_ = 0;
  std::size_t queued_max_ = 0, queued_last_ = 0;
};

}  // namespace

KESTREL_NODE(TestSlow, "test_slow");
