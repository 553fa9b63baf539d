#include "test_value.hpp"

namespace {

// A source: emits one shared frame and a counter per tick, then ends the stream.
class TestCounter final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test source: per tick emits the same shared frame and the value seq + feedback.\n"
        "  {\"id\": \"src\", \"type\": \"test_counter\", \"params\": {\"count\": 100}}");
    s.input<kestrel_test::Value>("feedback").optional().latest().doc("added to the value");
    s.output<kestrel::Image>("image")
        .encodings({"bgr8"})
        .size_from([](const kestrel::Params& p) {
          return std::pair(p.get<int>("width"), p.get<int>("height"));
        })
        .doc("one frame, shared by every tick");
    s.output<kestrel_test::Value>("value").doc("seq + the newest feedback");
    s.param<std::int64_t>("count", 10, "ticks before end of stream; 0: endless").range(0, 1e12);
    s.param<int>("width", 640, "frame width").range(1, 8192);
    s.param<int>("height", 480, "frame height").range(1, 8192);
  }
  void configure(const kestrel::Params& p) override {
    count_ = p.get<std::int64_t>("count");
    size_ = cv::Size(p.get<int>("width"), p.get<int>("height"));
  }
  void start() override {
    frame_ = std::make_shared<const kestrel::Image>(
        kestrel::Image{cv::Mat(size_, CV_8UC3, cv::Scalar(10, 20, 30)), "bgr8"});
  }
  void process(kestrel::Context& ctx) override {
    auto seq = static_cast<std::int64_t>(ctx.header().seq);
    if (count_ > 0 && seq >= count_) return ctx.end_of_stream();
    ctx.emit("image", frame_);
    if (!ctx.connected("value")) return;  // the feedback only changes the value
    auto fb = ctx.input<kestrel_test::Value>("feedback");
    ctx.emit("value", kestrel_test::Value{seq + (fb ? fb->v : 0)});
  }

 private:
  std::int64_t count_ = 0;
  cv::Size size_;
  std::shared_ptr<const kestrel::Image> frame_;
};

}  // namespace

KESTREL_NODE(TestCounter, "test_counter");
