#include <algorithm>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/atomic_file.hpp>
#include <kestrel/vision/glvq_model.hpp>
#include <kestrel/vision/types.hpp>
#include <stdexcept>

namespace {

// AR.Drone paper, training program (Figures 8-10): features and labels of a data set are
// collected, PCA is fitted and GLVQ (Sato & Yamada 1995) trained; the paper's eig_vec.csv and
// bobot.csv become one model file.
class GlvqTrain final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Collects (features, label) pairs; when the run ends fits PCA (covariance, eigen\n"
        "decomposition, components by eigenvalue) and trains GLVQ: for each sample, w1 the\n"
        "nearest prototype of its class (d1), w2 the nearest of another class (d2),\n"
        "mu = (d1 - d2)/(d1 + d2), f = 1/(1 + e^(-mu t)) with t the epoch, f' = f(1 - f),\n"
        "w1 += a f' d2/(d1+d2)^2 (x - w1), w2 -= a f' d1/(d1+d2)^2 (x - w2). Writes `out`\n"
        "(schemas/glvq_model.schema.json; replaced whole, never half-written, and not at all\n"
        "when the run failed); the same data and seed give the same bytes. Classes are the\n"
        "label names, sorted. Metrics: samples, train_accuracy.\n"
        "  {\"id\": \"train\", \"type\": \"glvq_train\",\n"
        "   \"inputs\": {\"features\": \"ccd.features\", \"label\": \"data.label\"},\n"
        "   \"params\": {\"pca_components\": 200, \"out\": \"../data/models/cap_glvq.json\"}}");
    s.input<kestrel::vision::FeatureSet>("features").doc("every item is a sample");
    s.input<kestrel::vision::Label>("label").doc("the class of this set's items");
    s.param<int>("pca_components", 200, "principal components kept").range(1, 100000);
    s.param<int>("prototypes_per_class", 4, "GLVQ prototypes per class").range(1, 1000);
    s.param<int>("epochs", 50, "passes over the data").range(1, 100000);
    s.param<double>("learning_rate", 0.5, "alpha of the update").range(1e-9, 1e6);
    s.param<std::int64_t>("seed", 1, "seed of the initial prototypes and the order").range(0, 1e15);
    s.param<std::filesystem::path>("out", std::filesystem::path(), "model file to write")
        .required();
  }
  void configure(const kestrel::Params& p) override {
    settings_.components = p.get<int>("pca_components");
    settings_.prototypes_per_class = p.get<int>("prototypes_per_class");
    settings_.epochs = p.get<int>("epochs");
    settings_.learning_rate = p.get<double>("learning_rate");
    settings_.seed = std::uint64_t(p.get<std::int64_t>("seed"));
    out_ = p.get<std::filesystem::path>("out");
    if (out_.empty()) throw kestrel::Error(kestrel::ErrorCode::kParam, "out is required");
  }
  void process(kestrel::Context& ctx) override {
    auto f = ctx.input<kestrel::vision::FeatureSet>("features");
    auto l = ctx.input<kestrel::vision::Label>("label");
    for (const auto& item : f->items) {
      if (!samples_.empty() && item.values.size() != samples_.front().size()) {
        throw kestrel::Error(kestrel::ErrorCode::kNode,
                             "sample " + std::to_string(samples_.size()) + " has " +
                                 std::to_string(item.values.size()) + " features, the first had " +
                                 std::to_string(samples_.front().size()));
      }
      samples_.push_back(item.values);
      names_.push_back(l->name);
    }
    ctx.metric("samples", samples_.size());
  }
  void stop() override {
    // A model fitted to what a failed run delivered must not replace a good one.
    if (context().run_failed()) {
      kestrel::vision::log_discarded(context().log(), out_);
      return;
    }
    if (samples_.empty()) {
      throw kestrel::Error(kestrel::ErrorCode::kNode, "no samples arrived; nothing written");
    }
    std::vector<std::string> classes = names_;
    std::sort(classes.begin(), classes.end());
    classes.erase(std::unique(classes.begin(), classes.end()), classes.end());
    Eigen::MatrixXf x(samples_.front().size(), long(samples_.size()));
    std::vector<int> y;
    for (std::size_t i = 0; i < samples_.size(); ++i) {
      x.col(long(i)) = samples_[i];
      y.push_back(
          int(std::lower_bound(classes.begin(), classes.end(), names_[i]) - classes.begin()));
    }
    kestrel::vision::GlvqModel model;
    try {
      model = kestrel::vision::train_glvq(x, y, classes, settings_);
    } catch (const std::invalid_argument& e) {
      throw kestrel::Error(kestrel::ErrorCode::kNode, std::string(e.what()) + "; nothing written");
    }
    // Known only now, in stop(): the report and the last sample of the series carry it.
    context().metric("train_accuracy", model.training["train_accuracy"]);
    model.save(out_);
    context().log().info(
        std::to_string(samples_.size()) + " samples, " + std::to_string(classes.size()) +
        " classes, " + std::to_string(settings_.components) + " components, train accuracy " +
        std::to_string(model.training["train_accuracy"].get<double>()) + " -> " + out_.string());
  }

 private:
  kestrel::vision::GlvqTraining settings_;
  std::filesystem::path out_;
  std::vector<Eigen::VectorXf> samples_;
  std::vector<std::string> names_;
};

}  // namespace

KESTREL_NODE(GlvqTrain, "glvq_train");
