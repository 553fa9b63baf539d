#include <kestrel/plugin.hpp>

namespace {

class TestThrow final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test node that throws: in configure, start, or on every `every`-th process call.\n"
        "  {\"id\": \"boom\", \"type\": \"test_throw\", \"inputs\": {\"image\": \"src.image\"},\n"
        "   \"params\": {\"stage\": \"process\", \"every\": 3}}");
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("image");
    s.param("stage", "process", "where to throw").choices({"configure", "start", "process"});
    s.param<int>("every", 1, "process: throw on calls every, 2*every, ...").range(1, 1000000);
    s.param("message", "test failure", "the exception's message");
  }
  void configure(const kestrel::Params& p) override {
    stage_ = p.get<std::string>("stage");
    every_ = p.get<int>("every");
    message_ = p.get<std::string>("message");
    if (stage_ == "configure") throw kestrel::Error(kestrel::ErrorCode::kParam, message_);
  }
  void start() override {
    if (stage_ == "start") throw std::runtime_error(message_);
  }
  void process(kestrel::Context& ctx) override {
    if (stage_ == "process" && ++calls_ % every_ == 0) throw std::runtime_error(message_);
    ctx.forward("image", "image");
  }

 private:
  std::string stage_, message_;
  int every_ = 1;
  int calls_ = 0;
};

}  // namespace

KESTREL_NODE(TestThrow, "test_throw");
