#include <stdlib.h>

#include <cstring>
#include <deque>
#include <opencv2/core.hpp>

#include "test_value.hpp"

namespace {

// Allocates a known number of bytes per frame, by one of the ways a node's memory comes about
// (operator new, a cv::Mat, an Eigen matrix, cv::fastMalloc, the malloc family), keeps the
// newest `keep` blocks itself and emits each block downstream.
class TestAlloc final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test allocator: `bytes` per frame as `kind` says: vector (operator new), mat\n"
        "(cv::Mat), eigen (Eigen::MatrixXf), fastmalloc (cv::fastMalloc), malloc, calloc,\n"
        "realloc (grown from bytes/16 by doubling, then to bytes), posix_memalign (4096),\n"
        "aligned_alloc (64); keeps the newest `keep`. In stop(), mallocs `stop_bytes` (kept\n"
        "until destroyed) and publishes them as metric `stop_bytes`.\n"
        "  {\"id\": \"alloc\", \"type\": \"test_alloc\", \"inputs\": {\"image\": \"src.image\"},\n"
        "   \"params\": {\"bytes\": 10000, \"keep\": 100, \"kind\": \"malloc\"}}");
    s.input<kestrel::Image>("image");
    s.output<kestrel_test::Blob>("blob");
    s.param<int>("bytes", 10000, "bytes per frame").range(1, 100000000);
    s.param<int>("keep", 0, "blocks the node itself keeps alive").range(0, 1000000);
    s.param("kind", "vector", "how to allocate")
        .choices({"vector", "mat", "eigen", "fastmalloc", "malloc", "calloc", "realloc",
                  "posix_memalign", "aligned_alloc"});
    s.param<int>("stop_bytes", 0, "bytes allocated in stop()").range(0, 100000000);
  }
  void configure(const kestrel::Params& p) override {
    bytes_ = static_cast<std::size_t>(p.get<int>("bytes"));
    keep_ = static_cast<std::size_t>(p.get<int>("keep"));
    kind_ = p.get<std::string>("kind");
    stop_bytes_ = static_cast<std::size_t>(p.get<int>("stop_bytes"));
  }
  void stop() override {
    if (stop_bytes_ == 0) return;
    stop_block_.p = ::malloc(stop_bytes_);
    stop_block_.release = ::free;
    if (!stop_block_.p) throw std::bad_alloc();
    std::memset(stop_block_.p, 1, stop_bytes_);
    context().metric("stop_bytes", stop_bytes_);
  }
  void process(kestrel::Context& ctx) override {
    auto blob = std::make_shared<kestrel_test::Blob>();
    if (kind_ == "vector") {
      blob->bytes.assign(bytes_, 1);
    } else if (kind_ == "mat") {
      blob->mat = cv::Mat(1, int(bytes_), CV_8UC1, cv::Scalar(1));
    } else if (kind_ == "eigen") {
      blob->eigen = Eigen::MatrixXf::Constant(1, Eigen::Index(bytes_ / sizeof(float)), 1.0f);
    } else {
      blob->raw = raw_block();
    }
    if (keep_ > 0) {
      kept_.push_back(blob);
      if (kept_.size() > keep_) kept_.pop_front();
    }
    ctx.emit("blob", std::shared_ptr<const kestrel_test::Blob>(std::move(blob)));
  }

 private:
  std::shared_ptr<kestrel_test::RawBlock> raw_block() {
    auto b = std::make_shared<kestrel_test::RawBlock>();
    b->release = ::free;
    b->size = bytes_;
    if (kind_ == "fastmalloc") {
      b->p = cv::fastMalloc(bytes_);
      b->release = cv::fastFree;
    } else if (kind_ == "malloc") {
      b->p = ::malloc(bytes_);
    } else if (kind_ == "calloc") {
      b->p = ::calloc(bytes_, 1);
    } else if (kind_ == "realloc") {
      std::size_t n = std::max<std::size_t>(bytes_ / 16, 1);
      b->p = ::malloc(n);
      while (n < bytes_) {
        n = std::min(n * 2, bytes_);
        void* q = ::realloc(b->p, n);
        if (!q) throw std::bad_alloc();  // b frees the block it still has
        b->p = q;
      }
    } else if (kind_ == "posix_memalign") {
      if (::posix_memalign(&b->p, 4096, bytes_) != 0) b->p = nullptr;
    } else if (kind_ == "aligned_alloc") {
      b->p = ::aligned_alloc(64, (bytes_ + 63) / 64 * 64);  // C11 (and ASan): whole alignments
    }
    if (!b->p) throw std::bad_alloc();
    std::memset(b->p, 1, bytes_);  // used, so no allocation can be optimised away
    return b;
  }

  std::size_t bytes_ = 0;
  std::size_t keep_ = 0;
  std::string kind_;
  std::size_t stop_bytes_ = 0;
  kestrel_test::RawBlock stop_block_;
  std::deque<std::shared_ptr<kestrel_test::Blob>> kept_;
};

}  // namespace

KESTREL_NODE(TestAlloc, "test_alloc");
