#include <time.h>

#include <chrono>
#include <cstdio>
#include <kestrel/plugin.hpp>
#include <thread>

namespace {

class TestSlow final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test slow node: sleeps or busy-waits `micros` per frame, then forwards it; and\n"
        "`start_micros` in start(), `stop_micros` in stop(). Busy means that much CPU time\n"
        "(so that a loaded machine does not change the CPU time the node uses).\n"
        "  {\"id\": \"slow\", \"type\": \"test_slow\", \"inputs\": {\"image\": \"src.image\"},\n"
        "   \"params\": {\"micros\": 1000}}");
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("image");
    s.param<int>("micros", 1000, "time per frame in microseconds").range(0, 10000000);
    s.param("mode", "sleep", "sleep (no CPU) or busy (burns CPU)").choices({"sleep", "busy"});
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
    busy_ = p.get<std::string>("mode") == "busy";
    if (int ms = p.get<int>("configure_ms")) {
      std::fprintf(stderr, "test_slow: configuring\n");
      std::this_thread::sleep_for(std::chrono::milliseconds(ms));
    }
  }
  void start() override { spend(start_, true); }
  void process(kestrel::Context& ctx) override {
    spend(micros_, true);
    ctx.forward("image", "image");
  }
  void stop() override { spend(stop_, true); }

 private:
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
  bool busy_ = false;
};

}  // namespace

KESTREL_NODE(TestSlow, "test_slow");
