#include <cstdio>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/types.hpp>
#include <map>

namespace {

// AR.Drone paper, validation program: every correct classification is a hit; accuracy is hits
// over samples. Here with the confusion matrix too.
class ClassifierEval final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Compares the classifier's verdict on each sample (the first item of `classes`) with\n"
        "its true `label` by class name. Metrics: accuracy, samples, confusion\n"
        "({true: {predicted: count}}); logged as a table when the run ends.\n"
        "  {\"id\": \"eval\", \"type\": \"classifier_eval\",\n"
        "   \"inputs\": {\"classes\": \"glvq.classes\", \"label\": \"data.label\"}}");
    s.input<kestrel::vision::Classes>("classes");
    s.input<kestrel::vision::Label>("label");
  }
  void process(kestrel::Context& ctx) override {
    auto c = ctx.input<kestrel::vision::Classes>("classes");
    auto l = ctx.input<kestrel::vision::Label>("label");
    if (c->items.empty()) {
      throw kestrel::Error(kestrel::ErrorCode::kNode, "a sample arrived with no verdict");
    }
    const std::string& predicted = c->items.front().name;
    ++confusion_[l->name][predicted];
    hits_ += predicted == l->name;
    ++samples_;
    ctx.metric("samples", samples_);
    ctx.metric("accuracy", double(hits_) / double(samples_));
    nlohmann::json m = nlohmann::json::object();
    for (const auto& [truth, row] : confusion_) {
      for (const auto& [pred, n] : row) m[truth][pred] = n;
    }
    ctx.metric("confusion", m);
  }
  void stop() override {
    if (!samples_) return;
    std::string text = "accuracy " + std::to_string(100.0 * double(hits_) / double(samples_)) +
                       "% of " + std::to_string(samples_) +
                       " samples; confusion (rows true, columns predicted):";
    for (const auto& [truth, row] : confusion_) {
      text += "\n  " + truth + ":";
      for (const auto& [pred, n] : row) text += " " + pred + "=" + std::to_string(n);
    }
    context().log().info(text);
  }

 private:
  std::map<std::string, std::map<std::string, std::int64_t>> confusion_;
  std::int64_t hits_ = 0, samples_ = 0;
};

}  // namespace

KESTREL_NODE(ClassifierEval, "classifier_eval");
