#include <chrono>
#include <condition_variable>
#include <mutex>
#include <set>
#include <thread>

#include "overlap.hpp"

namespace {

// Declared reentrant: an executor with several workers may run its calls at once. Its waits
// make an overlap, or calls that finish out of order, happen for certain rather than by
// chance; each wait is bounded, and one that runs out is counted (metric timeouts) instead of
// hanging the run.
class TestReentrant final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test node (reentrant): forwards the frame, and publishes in stop() the metrics\n"
        "max_concurrent, calls, met, reordered and timeouts. With `meet` N, the calls of seq\n"
        "below N wait until N calls are inside at once (met: they were); with `hold_even`, a\n"
        "call of even seq waits until the call of the next seq has finished (reordered: how\n"
        "many did). A wait gives up after `wait_s` and counts a timeout. configure_overlaps:\n"
        "how many times configure (a live change of micros) ran while a call was inside.\n"
        "  {\"id\": \"r\", \"type\": \"test_reentrant\", \"inputs\": {\"image\": \"src.image\"},\n"
        "   \"params\": {\"meet\": 2}}");
    s.reentrant();
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("image");
    s.param<int>("micros", 0, "sleep per call in microseconds").range(0, 1000000).live();
    s.param<int>("meet", 0, "calls of seq below this wait until this many are inside at once")
        .range(0, 1024);
    s.param<bool>("hold_even", false,
                  "a call of even seq waits until the call of the next seq has finished");
    s.param<double>("wait_s", 30, "longest wait before it counts a timeout").range(0.001, 3600);
  }
  void configure(const kestrel::Params& p) override {
    if (meter_.inside() > 0) configure_overlaps_.fetch_add(1);
    micros_ = std::chrono::microseconds(p.get<int>("micros"));
    meet_ = p.get<int>("meet");
    hold_even_ = p.get<bool>("hold_even");
    wait_ = std::chrono::duration_cast<std::chrono::nanoseconds>(
        std::chrono::duration<double>(p.get<double>("wait_s")));
  }
  void process(kestrel::Context& ctx) override {
    kestrel_test::OverlapMeter::Inside in(meter_);
    const std::uint64_t seq = ctx.header().seq;
    if (micros_.count() > 0) std::this_thread::sleep_for(micros_);
    std::unique_lock lock(mu_);
    if (meet_ > 0) {
      if (meter_.inside() >= meet_) met_ = true;
      cv_.notify_all();
      if (seq < std::uint64_t(meet_) && !cv_.wait_for(lock, wait_, [&] { return met_; }))
        ++timeouts_;
    }
    if (hold_even_ && seq % 2 == 0) {
      if (cv_.wait_for(lock, wait_, [&] { return finished_.count(seq + 1) > 0; }))
        ++reordered_;
      else
        ++timeouts_;
    }
    finished_.insert(seq);
    cv_.notify_all();
    lock.unlock();
    ctx.forward("image", "image");
  }
  void stop() override {
    auto& ctx = context();
    meter_.publish(ctx);
    std::lock_guard lock(mu_);
    ctx.metric("met", met_);
    ctx.metric("reordered", reordered_);
    ctx.metric("timeouts", timeouts_);
    ctx.metric("configure_overlaps", configure_overlaps_.load());
  }

 private:
  std::chrono::microseconds micros_{0};
  int meet_ = 0;
  bool hold_even_ = false;
  std::chrono::nanoseconds wait_{0};
  kestrel_test::OverlapMeter meter_;
  std::mutex mu_;
  std::condition_variable cv_;
  bool met_ = false;
  std::set<std::uint64_t> finished_;
  std::uint64_t reordered_ = 0, timeouts_ = 0;
  std::atomic<int> configure_overlaps_{0};
};

}  // namespace

KESTREL_NODE(TestReentrant, "test_reentrant");
