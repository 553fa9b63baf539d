#include <cstring>
#include <kestrel/plugin.hpp>
#include <opencv2/core.hpp>

namespace {

// AR.Drone paper, preprocessing step 2 (gray-level slicing): the dark cap on a light floor
// becomes a white blob on black, ready for the contour of the centroid-contour distance.
class GraySlice final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Gray-level slicing: pixels in [low, high] become 255, the rest 0.\n"
        "  {\"id\": \"slice\", \"type\": \"gray_slice\", \"inputs\": {\"image\": \"gray.image\"},\n"
        "   \"params\": {\"low\": 0, \"high\": 90}}");
    s.input<kestrel::Image>("image").encodings({"mono8"});
    s.output<kestrel::Image>("mask").follows("image").encodings({"mono8"}).doc(
        "255 inside [low, high], 0 elsewhere");
    // The thresholds a field engineer tunes on the vehicle while the graph runs.
    s.param<int>("low", 0, "lowest gray level kept").range(0, 255).live();
    s.param<int>("high", 90, "highest gray level kept").range(0, 255).live();
    s.rule("low <= high");
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override {
    low_ = p.get<int>("low");
    high_ = p.get<int>("high");
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    if (in->mat.type() != CV_8UC1) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           "gray_slice takes mono8, not " + in->encoding);
    }
    auto out = ctx.reuse<kestrel::Image>("mask");  // a frame of the same size keeps its block
    out->mat.create(in->mat.size(), CV_8UC1);
    // cv::inRange's result, without the heap buffer it takes for scalar bounds at every call,
    // 16 pixels a vector (GCC's vector extensions: SSE2 or NEON, the baseline). A pixel loop
    // is not vectorised at -O2: it took 31 us of a 176x144 frame's 530, 6 times what
    // cv::inRange takes. In [low, high] is (v - low) <= (high - low) in unsigned bytes; SSE2
    // compares signed bytes only, so both sides have their top bit flipped, which keeps their
    // order. A vector comparison gives 0xff or 0. (GCC compares vectors of 32 bytes byte by
    // byte where the build has no AVX2, hence 16.)
    using Bytes = unsigned char __attribute__((vector_size(16)));
    using SignedBytes = signed char __attribute__((vector_size(16)));
    const Bytes lo = Bytes{} + static_cast<unsigned char>(low_);
    const Bytes top = Bytes{} + static_cast<unsigned char>(0x80);
    const SignedBytes limit =
        SignedBytes{} + static_cast<signed char>(static_cast<unsigned char>(high_ - low_) ^ 0x80);
    const int cols = in->mat.cols;
    for (int y = 0; y < in->mat.rows; ++y) {
      const unsigned char* src = in->mat.ptr<unsigned char>(y);
      unsigned char* dst = out->mat.ptr<unsigned char>(y);
      int x = 0;
      for (; x + int(sizeof(Bytes)) <= cols; x += int(sizeof(Bytes))) {
        Bytes v;
        std::memcpy(&v, src + x, sizeof v);
        const SignedBytes biased = reinterpret_cast<SignedBytes>((v - lo) ^ top);
        const Bytes kept = reinterpret_cast<Bytes>(~(biased > limit));
        std::memcpy(dst + x, &kept, sizeof kept);
      }
      for (; x < cols; ++x) dst[x] = src[x] >= low_ && src[x] <= high_ ? 255 : 0;
    }
    out->encoding = "mono8";
    ctx.emit("mask", std::move(out));
  }

 private:
  int low_ = 0, high_ = 90;
};

}  // namespace

KESTREL_NODE(GraySlice, "gray_slice");
