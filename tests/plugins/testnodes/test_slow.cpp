#include <chrono>
#include <kestrel/plugin.hpp>
#include <thread>

namespace {

class TestSlow final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test slow node: sleeps or busy-waits `micros` per frame, then forwards it.\n"
        "  {\"id\": \"slow\", \"type\": \"test_slow\", \"inputs\": {\"image\": \"src.image\"},\n"
        "   \"params\": {\"micros\": 1000}}");
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("image");
    s.param<int>("micros", 1000, "time per frame in microseconds").range(0, 10000000);
    s.param("mode", "sleep", "sleep (no CPU) or busy (burns CPU)").choices({"sleep", "busy"});
  }
  void configure(const kestrel::Params& p) override {
    micros_ = std::chrono::microseconds(p.get<int>("micros"));
    busy_ = p.get<std::string>("mode") == "busy";
  }
  void process(kestrel::Context& ctx) override {
    if (busy_) {
      auto until = std::chrono::steady_clock::now() + micros_;
      while (std::chrono::steady_clock::now() < until) {
      }
    } else {
      std::this_thread::sleep_for(micros_);
    }
    ctx.forward("image", "image");
  }

 private:
  std::chrono::microseconds micros_{0};
  bool busy_ = false;
};

}  // namespace

KESTREL_NODE(TestSlow, "test_slow");
