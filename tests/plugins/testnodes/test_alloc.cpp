#include <deque>

#include "test_value.hpp"

namespace {

// Allocates a known number of bytes per frame, through operator new or as a cv::Mat, keeps
// the newest `keep` blocks itself and emits each block downstream.
class TestAlloc final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test allocator: `bytes` per frame (a vector or a cv::Mat), keeps the newest `keep`.\n"
        "  {\"id\": \"alloc\", \"type\": \"test_alloc\", \"inputs\": {\"image\": \"src.image\"},\n"
        "   \"params\": {\"bytes\": 10000, \"keep\": 100}}");
    s.input<kestrel::Image>("image");
    s.output<kestrel_test::Blob>("blob");
    s.param<int>("bytes", 10000, "bytes per frame").range(1, 100000000);
    s.param<int>("keep", 0, "blocks the node itself keeps alive").range(0, 1000000);
    s.param("kind", "vector", "how to allocate").choices({"vector", "mat"});
  }
  void configure(const kestrel::Params& p) override {
    bytes_ = p.get<int>("bytes");
    keep_ = static_cast<std::size_t>(p.get<int>("keep"));
    mat_ = p.get<std::string>("kind") == "mat";
  }
  void process(kestrel::Context& ctx) override {
    auto blob = std::make_shared<kestrel_test::Blob>();
    if (mat_) {
      blob->mat = cv::Mat(1, bytes_, CV_8UC1, cv::Scalar(1));
    } else {
      blob->bytes.assign(static_cast<std::size_t>(bytes_), 1);
    }
    if (keep_ > 0) {
      kept_.push_back(blob);
      if (kept_.size() > keep_) kept_.pop_front();
    }
    ctx.emit("blob", std::shared_ptr<const kestrel_test::Blob>(std::move(blob)));
  }

 private:
  int bytes_ = 0;
  std::size_t keep_ = 0;
  bool mat_ = false;
  std::deque<std::shared_ptr<kestrel_test::Blob>> kept_;
};

}  // namespace

KESTREL_NODE(TestAlloc, "test_alloc");
