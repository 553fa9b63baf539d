// The cap detector (grayscale, gray-level slice, 19 grid-check windows, CCD, PCA 200, GLVQ)
// under the sequential executor against a hand-written loop calling the same functions with
// no framework, on the same frames, alternating runs in one process. Prints both per frame
// and per window, and their ratio.
//
//   cap_vs_loop [--frames N] [--runs R] [--model FILE]
#include <algorithm>
#include <cstdio>
#include <kestrel/clock.hpp>
#include <kestrel/pipeline.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/ccd.hpp>
#include <kestrel/vision/glvq_model.hpp>
#include <kestrel/vision/grid.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <vector>

#include "cap_frames.hpp"

namespace kv = kestrel::vision;

namespace {

// What the nodes do, call for call, with none of the framework: the packets, the shared
// payloads and the per-call bookkeeping are what the comparison prices.
struct Loop {
  kv::GlvqModel model;
  std::vector<kv::GridWindow> grid = kv::grid_layout({176, 144}, 70, 2);
  int cap_class = 0;
  long found = 0;

  void frame(const cv::Mat& bgr) {
    cv::Mat gray, mask;
    cv::cvtColor(bgr, gray, cv::COLOR_BGR2GRAY);
    cv::inRange(gray, cv::Scalar(0), cv::Scalar(90), mask);
    const long d = model.feature_dim(), n = long(grid.size());
    Eigen::MatrixXf x(d, n);
    std::vector<cv::Rect2f> shapes(grid.size());
    std::vector<float> f(static_cast<std::size_t>(d));
    for (long i = 0; i < n; ++i) {
      cv::Rect r = grid[std::size_t(i)].box;
      auto blob = kv::ccd(mask(r), {35, 35}, int(d), kv::CcdNorm::kWindow, f.data(), false, true);
      if (blob)
        shapes[std::size_t(i)] = cv::Rect2f(float(blob->box.x + r.x), float(blob->box.y + r.y),
                                            float(blob->box.width), float(blob->box.height));
      x.col(i) = Eigen::Map<Eigen::VectorXf>(f.data(), d);
    }
    Eigen::MatrixXf z = model.project(x, model.components());
    std::vector<kestrel::Detection> dets;
    for (long i = 0; i < n; ++i) {
      auto v = model.classify(z.col(i));
      if (v.label == cap_class) dets.push_back({v.label, "cap", -v.mu, shapes[std::size_t(i)]});
    }
    std::stable_sort(dets.begin(), dets.end(), [](auto& a, auto& b) { return a.score > b.score; });
    found += !dets.empty();
  }
};

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  int n = 2000, runs = 7;
  std::string model_file = std::string(KESTREL_SOURCE_DIR) + "/graphs/models/cap_glvq.json";
  for (int i = 1; i + 1 < argc; i += 2) {
    std::string a = argv[i];
    if (a == "--frames")
      n = std::atoi(argv[i + 1]);
    else if (a == "--runs")
      runs = std::atoi(argv[i + 1]);
    else if (a == "--model")
      model_file = argv[i + 1];
    else {
      std::fprintf(stderr, "usage: cap_vs_loop [--frames N] [--runs R] [--model FILE]\n");
      return 2;
    }
  }
  const int distinct = 100;
  auto images = render_cap_frames(distinct);
  Loop loop;
  loop.model = kv::GlvqModel::load(model_file);
  loop.cap_class = loop.model.class_index("cap");

  const std::string graph = R"({"name": "cap_detector", "executor": {"kind": "sequential"},
    "nodes": [
      {"id": "camera", "type": "bench_replay", "params": {"count": )" +
                            std::to_string(n) + R"(, "distinct": )" + std::to_string(distinct) +
                            R"(}},
      {"id": "gray", "type": "grayscale", "inputs": {"image": "camera.image"}},
      {"id": "slice", "type": "gray_slice", "inputs": {"image": "gray.image"}, "params": {"low": 0, "high": 90}},
      {"id": "grid", "type": "grid_check", "inputs": {"image": "slice.mask"}},
      {"id": "windows", "type": "crop", "inputs": {"image": "slice.mask", "rois": "grid.rois"}},
      {"id": "ccd", "type": "ccd", "inputs": {"patches": "windows.patches"}, "params": {"normalize": "window", "align": "max"}},
      {"id": "pca", "type": "pca", "inputs": {"features": "ccd.features"}, "params": {"model": ")" +
                            model_file + R"("}},
      {"id": "glvq", "type": "glvq", "inputs": {"features": "pca.features"}, "params": {"model": ")" +
                            model_file + R"("}}
    ]})";
  auto registry = std::make_shared<kestrel::Registry>();
  registry->load(kestrel::Registry::search_dirs({KESTREL_BENCH_PLUGIN_DIR}));

  std::vector<double> framework_us, loop_us;
  long framework_found = 0;
  for (int r = 0; r < runs; ++r) {
    auto p = kestrel::Pipeline::from_decl(kestrel::parse_graph_text(graph, "cap_detector", "."),
                                          registry);
    long found = 0;
    p->tap("glvq.detections", [&](const kestrel::Packet& pk) {
      found += !pk.as<kestrel::Detections>()->items.empty();
    });
    kestrel::RunOptions o;
    o.stats_interval_s = 0;
    auto res = p->run(o);
    if (!res.ok) {
      std::fprintf(stderr, "cap_vs_loop: %s\n", res.error.c_str());
      return 1;
    }
    // The source only hands out pre-rendered frames; its calls are left in, as a camera
    // driver's would be.
    framework_us.push_back(double(res.wall_ns) / 1e3 / n);
    framework_found = found;

    loop.found = 0;
    std::int64_t t0 = kestrel::now_ns();
    for (int i = 0; i < n; ++i) loop.frame(images[std::size_t(i % distinct)]);
    loop_us.push_back(double(kestrel::now_ns() - t0) / 1e3 / n);
  }
  double fw = median(framework_us), lp = median(loop_us);
  std::printf(
      "cap detector, %d frames of 176x144, 19 windows, CCD 360, PCA %d, GLVQ %ld prototypes; "
      "median of %d alternating runs\n",
      n, loop.model.components(), long(loop.model.prototypes.rows()), runs);
  std::printf("%-28s %12s %12s %10s\n", "", "us/frame", "us/window", "found");
  std::printf("%-28s %12.1f %12.2f %9.1f%%\n", "hand-written loop", lp, lp / 19,
              100.0 * loop.found / n);
  std::printf("%-28s %12.1f %12.2f %9.1f%%\n", "Kestrel sequential", fw, fw / 19,
              100.0 * framework_found / n);
  std::printf("ratio Kestrel / loop: %.3f (target <= 1.10)\n", fw / lp);
  return framework_found == loop.found ? 0 : 1;
}
