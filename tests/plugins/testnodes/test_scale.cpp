#include <algorithm>
#include <chrono>
#include <thread>

#include "test_value.hpp"

namespace {

class TestScale final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test scaler: value = round(value * factor) + offset, clamped to [min, max], after\n"
        "sleeping delay_us.\n"
        "  {\"id\": \"x2\", \"type\": \"test_scale\", \"inputs\": {\"value\": \"src.value\"},\n"
        "   \"params\": {\"factor\": 2}}");
    s.input<kestrel_test::Value>("value");
    s.output<kestrel_test::Value>("value");
    s.param<double>("factor", 1.0, "multiplier").range(-1000, 1000).live();
    s.param<int>("offset", 0, "added after scaling").range(-1000000, 1000000).live();
    s.param("mode", "round", "how the product becomes an integer").choices({"round", "floor"});
    s.param<bool>("negate", false, "negate the result");
    s.param<int>("delay_us", 0, "sleep before emitting (a slow branch)").range(0, 10000000);
    s.param<std::int64_t>("min", -1'000'000'000'000, "lowest value emitted").live();
    s.param<std::int64_t>("max", 1'000'000'000'000, "highest value emitted").live();
    s.rule("min <= max");
  }
  void configure(const kestrel::Params& p) override {
    factor_ = p.get<double>("factor");
    offset_ = p.get<int>("offset");
    floor_ = p.get<std::string>("mode") == "floor";
    negate_ = p.get<bool>("negate");
    delay_ = std::chrono::microseconds(p.get<int>("delay_us"));
    min_ = p.get<std::int64_t>("min");
    max_ = p.get<std::int64_t>("max");
  }
  void process(kestrel::Context& ctx) override {
    double x = double(ctx.input<kestrel_test::Value>("value")->v) * factor_;
    auto v = std::clamp(static_cast<std::int64_t>(floor_ ? std::floor(x) : std::round(x)) + offset_,
                        min_, max_);
    if (delay_.count()) std::this_thread::sleep_for(delay_);
    ctx.emit("value", kestrel_test::Value{negate_ ? -v : v});
  }

 private:
  double factor_ = 1;
  int offset_ = 0;
  std::int64_t min_ = 0, max_ = 0;
  bool floor_ = false, negate_ = false;
  std::chrono::microseconds delay_{0};
};

}  // namespace

KESTREL_NODE(TestScale, "test_scale");
