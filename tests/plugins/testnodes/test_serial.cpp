#include <chrono>
#include <thread>

#include "overlap.hpp"

namespace {

// Not declared reentrant: an executor must never run two of its calls at once. It counts how
// many are inside at once, sleeping in each call so that an overlap, were there one, would
// last long enough to be seen.
class TestSerial final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test node (not reentrant): forwards the frame after sleeping `micros`, and publishes\n"
        "in stop() the metrics max_concurrent (most of its calls inside at once) and calls.\n"
        "  {\"id\": \"serial\", \"type\": \"test_serial\", \"inputs\": {\"image\": "
        "\"src.image\"}}");
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("image");
    s.param<int>("micros", 100, "sleep per call in microseconds").range(0, 1000000);
  }
  void configure(const kestrel::Params& p) override {
    micros_ = std::chrono::microseconds(p.get<int>("micros"));
  }
  void process(kestrel::Context& ctx) override {
    kestrel_test::OverlapMeter::Inside in(meter_);
    if (micros_.count() > 0) std::this_thread::sleep_for(micros_);
    ctx.forward("image", "image");
  }
  void stop() override { meter_.publish(context()); }

 private:
  std::chrono::microseconds micros_{0};
  kestrel_test::OverlapMeter meter_;
};

}  // namespace

KESTREL_NODE(TestSerial, "test_serial");
