#include <kestrel/plugin.hpp>
#include <opencv2/core.hpp>

// Two inputs matched frame by frame, typed and range-checked params, and a metric in the
// run report.
class Blend final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Blends two frames of one size: out = alpha * a + (1 - alpha) * b + offset.\n"
        "Publishes the mean gray level of the last output as metric `mean`.\n"
        "  {\"id\": \"mix\", \"type\": \"blend\", \"params\": {\"alpha\": 0.5},\n"
        "   \"inputs\": {\"a\": \"camera.image\", \"b\": \"invert.image\"}}");
    s.input<kestrel::Image>("a").doc("first frame");
    s.input<kestrel::Image>("b").doc("second frame, same size and type as a");
    s.output<kestrel::Image>("image").follows("a");
    s.param<double>("alpha", 0.5, "weight of a").range(0.0, 1.0);
    s.param<int>("offset", 0, "added to every pixel").range(-255, 255);
  }
  void configure(const kestrel::Params& p) override {
    alpha_ = p.get<double>("alpha");
    offset_ = p.get<int>("offset");
  }
  void process(kestrel::Context& ctx) override {
    auto a = ctx.input<kestrel::Image>("a");
    auto b = ctx.input<kestrel::Image>("b");
    if (a->mat.size() != b->mat.size() || a->mat.type() != b->mat.type()) {
      throw kestrel::Error(kestrel::ErrorCode::kNode, "inputs a and b differ in size or type");
    }
    kestrel::Image out{cv::Mat(), a->encoding};
    cv::addWeighted(a->mat, alpha_, b->mat, 1.0 - alpha_, offset_, out.mat);
    ctx.metric("mean", cv::mean(out.mat)[0]);
    ctx.emit("image", std::move(out));
  }

 private:
  double alpha_ = 0.5;
  int offset_ = 0;
};
KESTREL_NODE(Blend, "blend");
