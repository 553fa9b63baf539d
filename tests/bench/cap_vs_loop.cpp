// The cap detector (grayscale, gray-level slice, 19 grid-check windows, CCD, PCA 200, GLVQ)
// under the sequential executor against a hand-written loop calling the same functions with
// no framework, on the same frames, alternating runs in one process. Prints both per frame
// and per window, and their ratio. Then the pool executor, its camera rendering each frame
// as the synthetic_floor camera does, against a hand-written two-thread loop: one thread
// renders the frames, the other runs the same detector calls on them, a bounded queue between.
//
//   cap_vs_loop [--frames N] [--runs R] [--model FILE] [--only sequential|loop|pool|two]
//
// --only runs that one of the four alone, R times, and prints its time: for a profiler
// (perf record) to see one side.
#include <algorithm>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <deque>
#include <kestrel/clock.hpp>
#include <kestrel/pipeline.hpp>
#include <kestrel/types.hpp>
#include <kestrel/vision/ccd.hpp>
#include <kestrel/vision/glvq_model.hpp>
#include <kestrel/vision/grid.hpp>
#include <mutex>
#include <opencv2/imgproc.hpp>
#include <string>
#include <thread>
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

  // Its buffers are kept from frame to frame, as a hand-written loop would keep them (and as
  // the nodes keep theirs in pooled outputs and scratch).
  cv::Mat gray, mask;
  Eigen::MatrixXf x;
  std::vector<cv::Rect2f> shapes;
  std::vector<float> f;
  std::vector<kestrel::Detection> dets;
  kv::BlobWork work;

  void frame(const cv::Mat& bgr) {
    cv::cvtColor(bgr, gray, cv::COLOR_BGR2GRAY);
    cv::inRange(gray, cv::Scalar(0), cv::Scalar(90), mask);
    const long d = model.feature_dim(), n = long(grid.size());
    x.resize(d, n);
    shapes.assign(grid.size(), cv::Rect2f());
    f.resize(static_cast<std::size_t>(d));
    for (long i = 0; i < n; ++i) {
      cv::Rect r = grid[std::size_t(i)].box;
      const kv::Blob* blob =
          kv::ccd(mask(r), {35, 35}, int(d), kv::CcdNorm::kWindow, f.data(), work, false, true);
      if (blob)
        shapes[std::size_t(i)] = cv::Rect2f(float(blob->box.x + r.x), float(blob->box.y + r.y),
                                            float(blob->box.width), float(blob->box.height));
      x.col(i) = Eigen::Map<Eigen::VectorXf>(f.data(), d);
    }
    Eigen::MatrixXf z = model.project(x, model.components());
    dets.clear();
    for (long i = 0; i < n; ++i) {
      auto v = model.classify(z.col(i));
      if (v.label == cap_class) dets.push_back({v.label, "cap", -v.mu, shapes[std::size_t(i)]});
    }
    std::stable_sort(dets.begin(), dets.end(), [](auto& a, auto& b) { return a.score > b.score; });
    found += !dets.empty();
  }
};

// The two-thread program: `camera` renders frame after frame into a queue of `capacity`
// (Kestrel's default edge queue), the calling thread runs the detector on them. Returns
// microseconds per frame, from the first frame rendered to the last detected.
double two_thread_loop(Loop& loop, int n, std::size_t capacity) {
  CapFrames camera;  // the scene is built before the clock starts, as in the source's start()
  std::mutex mu;
  std::condition_variable changed;
  std::deque<cv::Mat> queue;
  std::int64_t t0 = kestrel::now_ns();
  std::thread render([&] {
    for (int i = 0; i < n; ++i) {
      cv::Mat f = camera.next();
      std::unique_lock lock(mu);
      changed.wait(lock, [&] { return queue.size() < capacity; });
      queue.push_back(std::move(f));
      changed.notify_all();
    }
  });
  for (int i = 0; i < n; ++i) {
    cv::Mat f;
    {
      std::unique_lock lock(mu);
      changed.wait(lock, [&] { return !queue.empty(); });
      f = std::move(queue.front());
      queue.pop_front();
      changed.notify_all();
    }
    loop.frame(f);
  }
  std::int64_t t1 = kestrel::now_ns();
  render.join();
  return double(t1 - t0) / 1e3 / n;
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  int n = 2000, runs = 7;
  std::string model_file = std::string(KESTREL_SOURCE_DIR) + "/graphs/models/cap_glvq.json";
  std::string only;
  if (argc % 2 == 0) {  // an option without its value
    std::fprintf(stderr, "cap_vs_loop: %s needs a value\n", argv[argc - 1]);
    return 2;
  }
  for (int i = 1; i + 1 < argc; i += 2) {
    std::string a = argv[i];
    if (a == "--frames")
      n = std::atoi(argv[i + 1]);
    else if (a == "--runs")
      runs = std::atoi(argv[i + 1]);
    else if (a == "--model")
      model_file = argv[i + 1];
    else if (a == "--only")
      only = argv[i + 1];
    else {
      std::fprintf(stderr,
                   "usage: cap_vs_loop [--frames N] [--runs R] [--model FILE] "
                   "[--only sequential|loop|pool|two]\n");
      return 2;
    }
  }
  if (n < 1 || runs < 1) {
    std::fprintf(stderr, "cap_vs_loop: --frames and --runs must be at least 1\n");
    return 2;
  }
  if (!only.empty() && only != "sequential" && only != "loop" && only != "pool" && only != "two") {
    std::fprintf(stderr, "cap_vs_loop: --only takes sequential, loop, pool or two, not '%s'\n",
                 only.c_str());
    return 2;
  }
  const int distinct = 100;
  auto images = render_cap_frames(distinct);
  Loop loop;
  loop.model = kv::GlvqModel::load(model_file);
  loop.cap_class = loop.model.class_index("cap");

  // The detector under executor `kind`; with `render`, its camera renders each frame.
  auto graph = [&](const std::string& kind, bool render) {
    return R"({"name": "cap_detector", "executor": {"kind": ")" + kind + R"("},
    "nodes": [
      {"id": "camera", "type": "bench_replay", "params": {"count": )" +
           std::to_string(n) + R"(, "distinct": )" + std::to_string(distinct) + R"(, "render": )" +
           (render ? "true" : "false") + R"(}},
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
  };
  auto registry = std::make_shared<kestrel::Registry>();
  registry->load(kestrel::Registry::search_dirs({KESTREL_BENCH_PLUGIN_DIR}));
  // One Kestrel run: microseconds per frame, and how many frames had a detection.
  auto kestrel_run = [&](const std::string& g, long& found) -> double {
    auto p =
        kestrel::Pipeline::from_decl(kestrel::parse_graph_text(g, "cap_detector", "."), registry);
    found = 0;
    p->tap("glvq.detections", [&](const kestrel::Packet& pk) {
      found += !pk.as<kestrel::Detections>()->items.empty();
    });
    kestrel::RunOptions o;
    o.stats_interval_s = 0;
    auto res = p->run(o);
    if (!res.ok) {
      std::fprintf(stderr, "cap_vs_loop: %s\n", res.error.c_str());
      std::exit(1);
    }
    return double(res.wall_ns) / 1e3 / n;
  };
  const std::string sequential = graph("sequential", false), pool = graph("pool", true);
  // Kestrel's default edge queue, which bounds the frames the pool has in flight.
  const std::size_t queue = 16;

  std::vector<double> framework_us, loop_us, pool_us, two_us;
  long framework_found = 0, pool_found = 0, two_found = 0;
  if (!only.empty()) {
    std::vector<double> us;
    for (int r = 0; r < runs; ++r) {
      long found = 0;
      if (only == "sequential") {
        us.push_back(kestrel_run(sequential, found));
      } else if (only == "pool") {
        us.push_back(kestrel_run(pool, found));
      } else if (only == "two") {
        us.push_back(two_thread_loop(loop, n, queue));
      } else {
        std::int64_t t0 = kestrel::now_ns();
        for (int i = 0; i < n; ++i) loop.frame(images[std::size_t(i % distinct)]);
        us.push_back(double(kestrel::now_ns() - t0) / 1e3 / n);
      }
    }
    std::printf("%s: %.1f us/frame, median of %d runs\n", only.c_str(), median(us), runs);
    return 0;
  }
  for (int r = 0; r < runs; ++r) {
    // The source only hands out pre-rendered frames; its calls are left in, as a camera
    // driver's would be.
    framework_us.push_back(kestrel_run(sequential, framework_found));

    loop.found = 0;
    std::int64_t t0 = kestrel::now_ns();
    for (int i = 0; i < n; ++i) loop.frame(images[std::size_t(i % distinct)]);
    loop_us.push_back(double(kestrel::now_ns() - t0) / 1e3 / n);

    pool_us.push_back(kestrel_run(pool, pool_found));
    const long one_thread_found = loop.found;
    loop.found = 0;
    two_us.push_back(two_thread_loop(loop, n, queue));
    two_found = loop.found;
    loop.found = one_thread_found;
  }
  double fw = median(framework_us), lp = median(loop_us);
  double pl = median(pool_us), two = median(two_us);
  std::printf(
      "cap detector, %d frames of 176x144, 19 windows, CCD 360, PCA %d, GLVQ %ld prototypes; "
      "median of %d alternating runs\n",
      n, loop.model.components(), long(loop.model.prototypes.rows()), runs);
  std::printf("%-40s %12s %12s %10s\n", "", "us/frame", "us/window", "found");
  std::printf("%-40s %12.1f %12.2f %9.1f%%\n", "hand-written loop", lp, lp / 19,
              100.0 * loop.found / n);
  std::printf("%-40s %12.1f %12.2f %9.1f%%\n", "Kestrel sequential", fw, fw / 19,
              100.0 * framework_found / n);
  std::printf("%-40s %12.1f %12.2f %9.1f%%\n", "hand-written two threads, camera renders", two,
              two / 19, 100.0 * two_found / n);
  std::printf("%-40s %12.1f %12.2f %9.1f%%\n", "Kestrel pool, camera renders", pl, pl / 19,
              100.0 * pool_found / n);
  std::printf("ratio Kestrel sequential / loop: %.3f (target <= 1.03)\n", fw / lp);
  std::printf("ratio Kestrel pool / two-thread loop: %.3f\n", pl / two);
  // Each side of each pair saw the same frames: the same detections, or a bug.
  return framework_found == loop.found && pool_found == two_found ? 0 : 1;
}
