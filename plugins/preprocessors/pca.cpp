// Eigen's matrix product packs its operands into a buffer of about 256 KB here (200 x 360 by
// 360 x 19), taken from the heap at every call above Eigen's 128 KB stack limit. Raised for
// this file, the buffer goes on the stack: same blocking, same sums, no allocation per frame.
// No other file of this plugin multiplies float matrices, so no other copy of the product
// code with the default limit can stand in for this one.
// Nothing may include Eigen before this line, a precompiled header included: the limit
// would then be Eigen's default, with no error (plugins/preprocessors/CMakeLists.txt keeps
// this file out of the plugin's precompiled header).
#ifdef EIGEN_WORLD_VERSION
#error "Eigen was included before EIGEN_STACK_ALLOCATION_LIMIT was set"
#endif
#define EIGEN_STACK_ALLOCATION_LIMIT (1 << 20)

#include <kestrel/plugin.hpp>
#include <kestrel/vision/glvq_model.hpp>
#include <kestrel/vision/types.hpp>

namespace {

// A context's matrices, kept between calls: the features, centred, and their projection.
// They only grow: a frame with fewer windows (grid_check's early exit) uses their first
// columns instead of reallocating them.
struct Work {
  Eigen::MatrixXf x, centred, z;
};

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
    // The model's lengths, read at validate time (a few ms for the shipped 200 x 360 model),
    // so a chain of the wrong length fails before the first frame.
    s.input<kestrel::vision::FeatureSet>("features")
        .length_from([](const kestrel::Params& p) { return model(p).feature_dim(); })
        .doc("the model's feature length per item");
    s.output<kestrel::vision::FeatureSet>("features")
        .length_from([](const kestrel::Params& p) { return components(p, model(p)); })
        .doc("components values per item");
    s.param<std::filesystem::path>("model", std::filesystem::path(), "model file")
        .existing_file()
        .required();
    s.param<int>("components", 0, "components kept; 0: all the model holds").range(0, 100000);
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override {
    path_ = p.get<std::filesystem::path>("model");
    k_ = p.get<int>("components");
    if (path_.empty()) throw kestrel::Error(kestrel::ErrorCode::kParam, "model is required");
  }
  void start() override {
    model_ = kestrel::vision::GlvqModel::load(path_);
    k_ = components(path_, k_, model_);
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::vision::FeatureSet>("features");
    const long d = model_.feature_dim(), n = long(in->items.size());
    Work& w = ctx.scratch<Work>();
    if (w.x.rows() != d || w.x.cols() < n) {
      w.x.resize(d, n);
      w.centred.resize(d, n);
      w.z.resize(k_, n);
    }
    auto x = w.x.leftCols(n);
    auto centred = w.centred.leftCols(n);
    auto z = w.z.leftCols(n);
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
    // GlvqModel::project's U_k (x - mean), evaluated into this context's matrices.
    centred = x.colwise() - model_.mean;
    z.noalias() = model_.basis.topRows(k_) * centred;
    // Rois, labels and shapes stay; values are projected. Pooled: the vectors keep their
    // capacity and each item its k values.
    auto out = ctx.reuse<kestrel::vision::FeatureSet>("features");
    out->frame_size = in->frame_size;
    out->shapes = in->shapes;
    out->items.resize(in->items.size());
    for (long i = 0; i < n; ++i) {
      auto& item = out->items[std::size_t(i)];
      item.values = z.col(i);
      item.roi = in->items[std::size_t(i)].roi;
      item.label = in->items[std::size_t(i)].label;
    }
    ctx.emit("features", std::move(out));
  }

 private:
  static kestrel::vision::GlvqModel model(const kestrel::Params& p) {
    return kestrel::vision::GlvqModel::load(p.get<std::filesystem::path>("model"));
  }
  static int components(const kestrel::Params& p, const kestrel::vision::GlvqModel& m) {
    return components(p.get<std::filesystem::path>("model"), p.get<int>("components"), m);
  }
  // The components kept: `k` (0: all the model holds), at most the model's.
  static int components(const std::filesystem::path& path, int k,
                        const kestrel::vision::GlvqModel& m) {
    if (k > m.components()) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, "components " + std::to_string(k) +
                                                           " exceeds the " +
                                                           std::to_string(m.components()) +
                                                           " of model '" + path.string() + "'");
    }
    return k == 0 ? m.components() : k;
  }

  std::filesystem::path path_;
  int k_ = 0;
  kestrel::vision::GlvqModel model_;
};

}  // namespace

KESTREL_NODE(Pca, "pca");
