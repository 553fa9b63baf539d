// Embedding the runtime: load a graph through the C++ API, tap a port to read packets in
// C++, run it, and read the accounting totals.
//
//   embed GRAPH.json NODE.PORT
//
// Prints how many frames the tap saw and their mean gray level, then each node's calls, CPU
// share and peak live memory.
#include <cstdio>
#include <kestrel/pipeline.hpp>
#include <kestrel/types.hpp>
#include <mutex>
#include <opencv2/core.hpp>

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: embed GRAPH.json NODE.PORT\n");
    return 2;
  }
  try {
    auto registry = std::make_shared<kestrel::Registry>();
    registry->load(kestrel::Registry::search_dirs({}));  // KESTREL_PLUGIN_PATH, then the install
    auto pipeline = kestrel::Pipeline::load(argv[1], registry);

    // Taps run on the producing node's thread: keep what they touch thread-safe.
    std::mutex mu;
    std::size_t frames = 0;
    double gray_sum = 0;
    pipeline->tap(argv[2], [&](const kestrel::Packet& p) {
      if (auto img = p.as<kestrel::Image>()) {
        std::lock_guard lock(mu);
        ++frames;
        gray_sum += cv::mean(img->mat)[0];
      }
    });

    kestrel::RunResult r = pipeline->run();
    if (!r.ok) {
      std::fprintf(stderr, "run failed: %s\n", r.error.c_str());
      return 1;
    }
    std::printf("tapped %s: %zu frames, mean gray %.2f\n", argv[2], frames,
                frames ? gray_sum / double(frames) : 0.0);
    for (const auto& n : r.nodes) {
      std::printf("node %s: %llu calls, cpu %.2f%%, peak live %lld bytes\n", n.id.c_str(),
                  static_cast<unsigned long long>(n.calls), n.cpu_share * 100,
                  static_cast<long long>(n.peak_live_bytes));
    }
    std::printf("process: %.1f fps, peak rss %.1f MB\n", r.process.achieved_fps,
                double(r.process.peak_rss_bytes) / 1e6);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "embed: %s\n", e.what());
    return 2;
  }
  return 0;
}
