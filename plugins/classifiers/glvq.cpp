#include <algorithm>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/glvq_model.hpp>
#include <kestrel/vision/types.hpp>

namespace {

// AR.Drone paper, Section 2: at test time "the LVQ family algorithm only used distance
// calculation": nearest prototype by squared Euclidean distance, and eq. (2) as confidence.
class Glvq final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Classifies every feature vector by its nearest GLVQ prototype (squared Euclidean\n"
        "distance d1; d2 to the nearest prototype of another class) and the confidence\n"
        "mu = (d1 - d2) / (d1 + d2), from -1 (on a prototype) to 0 (on the border).\n"
        "`classes`: every verdict, in input order. `detections`: the windows of\n"
        "`target_class` with score -mu >= min_score, best first, box = the shape's box\n"
        "(ccd: the blob) or the window; the first is the frame's target.\n"
        "  {\"id\": \"glvq\", \"type\": \"glvq\", \"inputs\": {\"features\": \"pca.features\"},\n"
        "   \"params\": {\"model\": \"models/cap_glvq.json\"}}");
    // The prototypes' length, read from the model at validate time: a pca of another model (or
    // other components) upstream fails before the first frame.
    s.input<kestrel::vision::FeatureSet>("features")
        .length_from([](const kestrel::Params& p) {
          return int(kestrel::vision::GlvqModel::load(p.get<std::filesystem::path>("model"))
                         .prototypes.cols());
        })
        .doc("projected as the model's prototypes");
    s.output<kestrel::vision::Classes>("classes").doc("a verdict per feature vector");
    s.output<kestrel::Detections>("detections").doc("target-class windows, best first");
    s.param<std::filesystem::path>("model", std::filesystem::path(), "model file")
        .existing_file()
        .required();
    s.param("target_class", "cap", "class reported as detections (when they are wired)");
    s.param<double>("min_score", 0.0, "least -mu of a detection").range(0, 1);
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override {
    path_ = p.get<std::filesystem::path>("model");
    target_name_ = p.get<std::string>("target_class");
    min_score_ = float(p.get<double>("min_score"));
    if (path_.empty()) throw kestrel::Error(kestrel::ErrorCode::kParam, "model is required");
  }
  void start() override {
    model_ = kestrel::vision::GlvqModel::load(path_);
    target_ = model_.class_index(target_name_);
    // Only `detections` needs the target class: a model without it still classifies.
    if (target_ < 0 && context().connected("detections")) {
      throw kestrel::Error(
          kestrel::ErrorCode::kParam,
          "target_class '" + target_name_ + "' is not a class of model '" + path_.string() + "'");
    }
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::vision::FeatureSet>("features");
    // Pooled payloads: their vectors keep their capacity, and a class name assigned over an
    // earlier one its characters.
    auto classes = ctx.reuse<kestrel::vision::Classes>("classes");
    classes->frame_size = in->frame_size;
    classes->items.resize(in->items.size());
    std::shared_ptr<kestrel::Detections> dets;  // null: nobody reads them
    if (ctx.connected("detections")) {
      dets = ctx.reuse<kestrel::Detections>("detections");
      dets->frame_size = in->frame_size;
      dets->items.clear();
      dets->items.reserve(in->items.size());  // every window may be a target: never grows later
    }
    const long k = model_.prototypes.cols();
    for (std::size_t i = 0; i < in->items.size(); ++i) {
      const auto& item = in->items[i];
      if (item.values.size() != k) {
        throw kestrel::Error(kestrel::ErrorCode::kNode,
                             "item " + std::to_string(i) + " has " +
                                 std::to_string(item.values.size()) +
                                 " values, the prototypes of '" + path_.string() + "' have " +
                                 std::to_string(k) + " (is pca using the same model?)");
      }
      auto v = model_.classify(item.values);
      cv::Rect2f shape = i < in->shapes.size() ? in->shapes[i] : cv::Rect2f();
      auto& c = classes->items[i];
      c.label = v.label;
      c.name = model_.classes[std::size_t(v.label)];
      c.distance = v.d1;
      c.mu = v.mu;
      c.roi = item.roi;
      c.shape = shape;
      if (dets && v.label == target_ && -v.mu >= min_score_) {
        cv::Rect2f box = shape.empty() ? cv::Rect2f(item.roi) : shape;
        dets->items.emplace_back();
        kestrel::Detection& d = dets->items.back();
        d.label = v.label;
        d.name = target_name_;
        d.score = -v.mu;
        d.box = box;
      }
    }
    ctx.emit("classes", std::move(classes));
    if (dets) {
      // Insertion sort, stable as std::stable_sort but without its buffer: a frame has a
      // handful of detections.
      auto& items = dets->items;
      for (std::size_t i = 1; i < items.size(); ++i) {
        for (std::size_t j = i; j > 0 && items[j].score > items[j - 1].score; --j) {
          std::swap(items[j], items[j - 1]);
        }
      }
      ctx.emit("detections", std::move(dets));
    }
  }

 private:
  std::filesystem::path path_;
  std::string target_name_;
  float min_score_ = 0;
  int target_ = -1;
  kestrel::vision::GlvqModel model_;
};

}  // namespace

KESTREL_NODE(Glvq, "glvq");
