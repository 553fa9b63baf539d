// The cap mission's graphs end to end: data set, training, evaluation and closed-loop flight.
#include <gtest/gtest.h>

#include <Eigen/Core>
#include <algorithm>
#include <filesystem>
#include <fstream>
#include <kestrel/pipeline.hpp>
#include <kestrel/vision/glvq_model.hpp>
#include <kestrel/vision/types.hpp>

#include "test_util.hpp"

namespace fs = std::filesystem;
namespace kv = kestrel::vision;
using kestrel::test::run_graph;

namespace {

const fs::path kGraphs = fs::path(KESTREL_SOURCE_DIR) / "graphs";

std::string bytes(const fs::path& f) {
  std::ifstream in(f, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// The verdict of every held-out patch under `model` (eval_cap_glvq.json on `test_dir`), in
// input order, and the graph's accuracy.
struct Verdicts {
  std::vector<int> labels;
  double accuracy = 0;
};
Verdicts evaluate(const fs::path& model, const fs::path& test_dir) {
  auto p = kestrel::Pipeline::load(kGraphs / "eval_cap_glvq.json", kestrel::test::registry(),
                                   {"data.dir=" + test_dir.string(), "pca.model=" + model.string(),
                                    "glvq.model=" + model.string()});
  Verdicts v;
  p->tap("glvq.classes", [&](const kestrel::Packet& pk) {  // sequential: one thread
    auto classes = pk.as<kv::Classes>();
    ASSERT_NE(classes, nullptr);
    for (const auto& item : classes->items) v.labels.push_back(item.label);
  });
  kestrel::RunOptions o;
  o.stats_interval_s = 0;
  auto r = p->run(o);
  EXPECT_TRUE(r.ok) << model << ": " << r.error;
  const auto* eval = r.find("eval");
  EXPECT_NE(eval, nullptr);
  if (eval) {
    EXPECT_EQ(eval->metrics.at("samples"), 600) << model;
    v.accuracy = eval->metrics.at("accuracy").get<double>();
  }
  return v;
}

// A retrained model must behave as the shipped one, not match it bit for bit: the training
// is deterministic on one machine, but another CPU rounds differently (Eigen picks its
// product blocking from the cache sizes CPUID reports, glibc picks expf per CPU), and GLVQ can
// turn one flipped winner into another local optimum. `fresh` is checked against `shipped`.
void expect_behaves_as_shipped(const fs::path& fresh_file, const fs::path& test_dir,
                               const Verdicts& shipped_verdicts) {
  SCOPED_TRACE(fresh_file.string());
  auto fresh = kv::GlvqModel::load(fresh_file);
  auto shipped = kv::GlvqModel::load(kGraphs / "models" / "cap_glvq.json");
  EXPECT_EQ(fresh.classes, shipped.classes);
  EXPECT_EQ(fresh.prototype_labels, shipped.prototype_labels);
  EXPECT_EQ(fresh.feature_dim(), shipped.feature_dim());
  ASSERT_EQ(fresh.eigenvalues.size(), shipped.eigenvalues.size());
  // PCA is a double-precision eigen decomposition of the same covariance: its spectrum agrees
  // far beyond GLVQ's sensitivity. Relative to the largest eigenvalue, since the smallest kept
  // ones are close to zero.
  double scale = shipped.eigenvalues.cwiseAbs().maxCoeff();
  double worst = (fresh.eigenvalues - shipped.eigenvalues).cwiseAbs().maxCoeff() / scale;
  EXPECT_LT(worst, 1e-4) << "eigenvalues differ by " << worst << " of the largest";
  for (int i = 0; i < std::min<int>(10, int(shipped.eigenvalues.size())); ++i) {
    EXPECT_NEAR(fresh.eigenvalues[i], shipped.eigenvalues[i], 1e-4 * shipped.eigenvalues[i])
        << "eigenvalue " << i;
  }

  Verdicts v = evaluate(fresh_file, test_dir);
  EXPECT_GE(v.accuracy, 0.95);
  EXPECT_NEAR(v.accuracy, shipped_verdicts.accuracy, 0.01);
  ASSERT_EQ(v.labels.size(), shipped_verdicts.labels.size());
  std::size_t same = 0;
  for (std::size_t i = 0; i < v.labels.size(); ++i)
    same += v.labels[i] == shipped_verdicts.labels[i];
  EXPECT_GE(double(same) / double(v.labels.size()), 0.98)
      << same << " of " << v.labels.size() << " held-out verdicts agree with the shipped model's";
}

// make_cap_dataset -> train_cap_glvq -> eval_cap_glvq, as shipped but into a scratch folder.
// Two trainings on one machine give the same bytes; the model behaves as the shipped one,
// also when Eigen blocks its products for other cache sizes (as on another CPU).
TEST(CapMission, RetrainingFromTheGraphsBehavesAsTheShippedModel) {
#ifdef KESTREL_SANITIZED
  // Three minutes of Debug Eigen for one training under ASan, a tenth of CI's time: the
  // training code runs under ASan in vision_test on small data, the data-set graph in
  // Graphs.make_cap_dataset.
  GTEST_SKIP() << "the full training is not run under sanitizers";
#endif
  fs::path d = kestrel::test::scratch_dir("cap_mission");
  run_graph("make_cap_dataset.json",
            {"train_set.dir=" + (d / "train").string(), "test_set.dir=" + (d / "test").string()},
            "train_set");
  auto train = [&](const fs::path& out) {
    return run_graph("train_cap_glvq.json",
                     {"data.dir=" + (d / "train").string(), "train.out=" + out.string()}, "train");
  };
  auto m = train(d / "model.json");
  EXPECT_EQ(m["samples"], 2000);

  Verdicts shipped = evaluate(kGraphs / "models" / "cap_glvq.json", d / "test");
  EXPECT_GE(shipped.accuracy, 0.95);
  expect_behaves_as_shipped(d / "model.json", d / "test", shipped);

  train(d / "again.json");
  EXPECT_EQ(bytes(d / "model.json"), bytes(d / "again.json")) << "same data and seed, other bytes";

  // Other cache sizes (an AMD EPYC's 48 KB L1d, 1 MB L2, 32 MB L3): Eigen's GEMM then blocks
  // the covariance product differently and sums in another order. Eigen's settings are one
  // per process (kestrel_vision's inline copies bind to the test binary's), so the training
  // graph below runs with them.
  std::ptrdiff_t l1 = Eigen::l1CacheSize(), l2 = Eigen::l2CacheSize(), l3 = Eigen::l3CacheSize();
  Eigen::setCpuCacheSizes(48 * 1024, 1024 * 1024, 32 * 1024 * 1024);
  train(d / "other_cpu.json");
  Eigen::setCpuCacheSizes(l1, l2, l3);
  expect_behaves_as_shipped(d / "other_cpu.json", d / "test", shipped);
  // GLVQ trains in double: the other rounding moves the prototypes by float rounding only
  // (1e-8 here), it does not lead to another optimum.
  auto here = kv::GlvqModel::load(d / "model.json"),
       there = kv::GlvqModel::load(d / "other_cpu.json");
  EXPECT_LT((here.prototypes - there.prototypes).cwiseAbs().maxCoeff(), 1e-4);
  fs::remove_all(d);
}

struct Flight {
  const char* path;
  int seed;
};

class ClosedLoop : public testing::TestWithParam<Flight> {};

// The simulated drone follows the cap: in view >= 95% of frames, centre error after settling
// under 10% of the frame width (17.6 px of 176).
TEST_P(ClosedLoop, KeepsTheCapInViewAndNearTheCentre) {
  const Flight f = GetParam();
  auto m = run_graph(
      "cap_tracker_closed_loop.json",
      {std::string("camera.path=") + f.path, "camera.seed=" + std::to_string(f.seed)}, "score");
  EXPECT_EQ(m["frames"], 600);
  EXPECT_GE(m["in_view_fraction"].get<double>(), 0.95) << m.dump();
  EXPECT_LT(m["center_error_mean_px"].get<double>(), 17.6) << m.dump();
  EXPECT_GE(m["precision"].get<double>(), 0.8) << m.dump();
}

INSTANTIATE_TEST_SUITE_P(ThreeSeedsTwoPaths, ClosedLoop,
                         testing::Values(Flight{"circle", 1}, Flight{"circle", 2},
                                         Flight{"circle", 3}, Flight{"line", 1}, Flight{"line", 2},
                                         Flight{"line", 3}),
                         [](const auto& info) {
                           return std::string(info.param.path) + "_seed" +
                                  std::to_string(info.param.seed);
                         });

// Open loop, the default demo: the cap circling under a hovering camera is found in nearly
// every frame, and where it is.
TEST(CapMission, TrackerFindsTheCirclingCap) {
  auto m = run_graph("cap_tracker.json", {}, "score");
  EXPECT_EQ(m["frames"], 300);
  EXPECT_GE(m["recall"].get<double>(), 0.9) << m.dump();
  EXPECT_GE(m["precision"].get<double>(), 0.9) << m.dump();
  EXPECT_LT(m["target_error_mean_px"].get<double>(), 4.0) << m.dump();
}

}  // namespace
