// The cap mission's graphs end to end: data set, training, evaluation and closed-loop flight.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <kestrel/pipeline.hpp>
#include <kestrel/vision/glvq_model.hpp>

#include "test_util.hpp"

namespace fs = std::filesystem;
namespace kv = kestrel::vision;

namespace {

const fs::path kGraphs = fs::path(KESTREL_SOURCE_DIR) / "graphs";

nlohmann::json run_graph(const std::string& graph, const std::vector<std::string>& sets,
                         const std::string& node) {
  auto p = kestrel::Pipeline::load(kGraphs / graph, kestrel::test::registry(), sets);
  kestrel::RunOptions o;
  o.stats_interval_s = 0;
  auto r = p->run(o);
  EXPECT_TRUE(r.ok) << graph << ": " << r.error;
  const auto* n = r.find(node);
  return n ? nlohmann::json(n->metrics) : nlohmann::json();
}

std::string bytes(const fs::path& f) {
  std::ifstream in(f, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

// make_cap_dataset -> train_cap_glvq -> eval_cap_glvq, as shipped but into a scratch folder:
// the retrained model is the shipped one, and it passes the accuracy bar on held-out data.
TEST(CapMission, RetrainingFromTheGraphsGivesTheShippedModel) {
  fs::path d = fs::temp_directory_path() / "kestrel_cap_mission";
  fs::remove_all(d);
  run_graph("make_cap_dataset.json",
            {"train_set.dir=" + (d / "train").string(), "test_set.dir=" + (d / "test").string()},
            "train_set");
  auto train = [&](const fs::path& out) {
    return run_graph("train_cap_glvq.json",
                     {"data.dir=" + (d / "train").string(), "train.out=" + out.string()}, "train");
  };
  auto m = train(d / "model.json");
  EXPECT_EQ(m["samples"], 2000);
#ifndef KESTREL_SANITIZED  // minutes under ASan; vision_test checks the same on small data
  train(d / "again.json");
  EXPECT_EQ(bytes(d / "model.json"), bytes(d / "again.json")) << "same data and seed, other bytes";
#endif

  auto fresh = kv::GlvqModel::load(d / "model.json");
  auto shipped = kv::GlvqModel::load(kGraphs / "models" / "cap_glvq.json");
  EXPECT_EQ(fresh.classes, shipped.classes);
  EXPECT_EQ(fresh.prototype_labels, shipped.prototype_labels);
  ASSERT_EQ(fresh.basis.rows(), shipped.basis.rows());
  ASSERT_EQ(fresh.prototypes.rows(), shipped.prototypes.rows());
  // Equal up to rounding: a build on another CPU may round a last bit differently.
  EXPECT_LT((fresh.mean - shipped.mean).cwiseAbs().maxCoeff(), 1e-4);
  EXPECT_LT((fresh.basis - shipped.basis).cwiseAbs().maxCoeff(), 1e-3);
  EXPECT_LT((fresh.prototypes - shipped.prototypes).cwiseAbs().maxCoeff(), 1e-3);

  for (const fs::path& model : {d / "model.json", kGraphs / "models" / "cap_glvq.json"}) {
    auto e = run_graph("eval_cap_glvq.json",
                       {"data.dir=" + (d / "test").string(), "pca.model=" + model.string(),
                        "glvq.model=" + model.string()},
                       "eval");
    EXPECT_EQ(e["samples"], 600);
    EXPECT_GE(e["accuracy"].get<double>(), 0.95) << model;
  }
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
