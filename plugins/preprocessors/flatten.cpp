#include <kestrel/plugin.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgproc.hpp>

namespace {

// Any image as a feature vector (its pixels, row by row), so any image data set can go
// through pca, glvq_train and glvq without a shape extractor.
class Flatten final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Turns an image into one feature vector: optionally resized to width x height (area\n"
        "interpolation), then every channel value row by row, multiplied by `scale`.\n"
        "  {\"id\": \"pixels\", \"type\": \"flatten\", \"inputs\": {\"image\": \"gray.image\"},\n"
        "   \"params\": {\"width\": 16, \"height\": 16}}");
    s.input<kestrel::Image>("image").doc("any encoding, any depth");
    // Its length is width x height x the input's channels: the channels come from the frame,
    // so it is not declared.
    s.output<kestrel::vision::FeatureSet>("features").doc("one item, roi = the whole image");
    s.param<int>("width", 0, "resize to this width first; 0: keep").range(0, 4096);
    s.param<int>("height", 0, "resize to this height first; 0: keep").range(0, 4096);
    s.param<double>("scale", 1.0 / 255.0, "factor applied to every value").range(-1e6, 1e6);
    s.rule("width and height are both set, or both 0", {"width", "height"},
           [](const kestrel::Params& p) {
             return (p.get<int>("width") == 0) == (p.get<int>("height") == 0);
           });
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override {
    size_ = {p.get<int>("width"), p.get<int>("height")};
    scale_ = p.get<double>("scale");
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    // This context's buffers: the resized image and its float copy, kept between calls.
    cv::Mat& resized = ctx.scratch<cv::Mat>(0);
    cv::Mat& f = ctx.scratch<cv::Mat>(1);
    const cv::Mat* m = &in->mat;
    if (size_.width && m->size() != size_) {
      cv::resize(*m, resized, size_, 0, 0, cv::INTER_AREA);
      m = &resized;
    }
    m->convertTo(f, CV_32F, scale_);  // into a block of its own: continuous even from a view
    auto out = ctx.reuse<kestrel::vision::FeatureSet>("features");
    out->frame_size = in->mat.size();
    out->items.resize(1);
    auto& item = out->items[0];
    item.values =
        Eigen::Map<const Eigen::VectorXf>(f.ptr<float>(), Eigen::Index(f.total()) * f.channels());
    item.roi = cv::Rect(cv::Point(0, 0), in->mat.size());
    item.label = -1;
    out->shapes.assign(1, cv::Rect2f());
    ctx.emit("features", std::move(out));
  }

 private:
  cv::Size size_;
  double scale_ = 1.0 / 255.0;
};

}  // namespace

KESTREL_NODE(Flatten, "flatten");
