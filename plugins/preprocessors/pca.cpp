#include <kestrel/plugin.hpp>
#include <kestrel/vision/glvq_model.hpp>
#include <kestrel/vision/types.hpp>

namespace {

// AR.Drone paper, Section 2 (Figure 4): features reduced by the PCA eigenvectors stored at
// training (the paper's eig_vec.csv; here the model file glvq_train writes).
class Pca final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Projects every feature vector onto the first `components` principal components of\n"
        "a model file (schemas/glvq_model.schema.json): z = U_k (x - mean).\n"
        "  {\"id\": \"pca\", \"type\": \"pca\", \"inputs\": {\"features\": \"ccd.features\"},\n"
        "   \"params\": {\"model\": \"models/cap_glvq.json\"}}");
    s.input<kestrel::vision::FeatureSet>("features");
    s.output<kestrel::vision::FeatureSet>("features").doc("components values per item");
    s.param<std::filesystem::path>("model", std::filesystem::path(), "model file")
        .existing_file()
        .required();
    s.param<int>("components", 0, "components kept; 0: all the model holds").range(0, 100000);
  }
  void configure(const kestrel::Params& p) override {
    path_ = p.get<std::filesystem::path>("model");
    k_ = p.get<int>("components");
    if (path_.empty()) throw kestrel::Error(kestrel::ErrorCode::kParam, "model is required");
  }
  void start() override {
    model_ = kestrel::vision::GlvqModel::load(path_);
    if (k_ == 0) k_ = model_.components();
    if (k_ > model_.components()) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, "components " + std::to_string(k_) +
                                                           " exceeds the " +
                                                           std::to_string(model_.components()) +
                                                           " of model '" + path_.string() + "'");
    }
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::vision::FeatureSet>("features");
    const long d = model_.feature_dim(), n = long(in->items.size());
    Eigen::MatrixXf x(d, n);
    for (long i = 0; i < n; ++i) {
      const auto& v = in->items[std::size_t(i)].values;
      if (v.size() != d) {
        throw kestrel::Error(kestrel::ErrorCode::kNode, "item " + std::to_string(i) + " has " +
                                                            std::to_string(v.size()) +
                                                            " features, model '" + path_.string() +
                                                            "' takes " + std::to_string(d));
      }
      x.col(i) = v;
    }
    Eigen::MatrixXf z = model_.project(x, k_);
    kestrel::vision::FeatureSet out;  // rois, labels and shapes stay; values are projected
    out.frame_size = in->frame_size;
    out.shapes = in->shapes;
    out.items.resize(in->items.size());
    for (long i = 0; i < n; ++i) {
      auto& item = out.items[std::size_t(i)];
      item.values = z.col(i);
      item.roi = in->items[std::size_t(i)].roi;
      item.label = in->items[std::size_t(i)].label;
    }
    ctx.emit("features", std::move(out));
  }

 private:
  std::filesystem::path path_;
  int k_ = 0;
  kestrel::vision::GlvqModel model_;
};

}  // namespace

KESTREL_NODE(Pca, "pca");
