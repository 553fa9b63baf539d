// Pass-through chain under a Kestrel executor: source -> K x test_pass -> sink, carrying one
// shared 640x480x3 frame. Prints one line of figures for tests/bench/passthrough.sh.
//
//   chain_bench --executor sequential|pipelined|pool --k K --frames N [--latency]
//               [--spin-us US] [--anticipate-us US] [--threads N] [--queue CAPACITY]
//               [--no-accounting] [--image]
//
// Throughput: unpaced, ns per hop = run wall time / (N * (K + 1)), K + 1 edges a frame.
// Latency (--latency): source paced at 1 kHz, one frame in flight; capture-to-last-stage
// latency p50/p99, after the first 10% of frames, divided by the K + 1 thread handoffs of the
// pipelined executor.
#include <cstdio>
#include <cstring>
#include <kestrel/clock.hpp>
#include <kestrel/pipeline.hpp>
#include <kestrel/stats.hpp>
#include <string>

int main(int argc, char** argv) {
  std::string executor = "sequential";
  int k = 1;
  long frames = 100000;
  bool latency = false;
  std::string spin, queue = "16", anticipate, threads;  // unset: the executor's defaults
  bool accounting = true, image = false;
  for (int i = 1; i < argc; ++i) {
    std::string a = argv[i];
    if (a == "--executor" && i + 1 < argc)
      executor = argv[++i];
    else if (a == "--k" && i + 1 < argc)
      k = std::atoi(argv[++i]);
    else if (a == "--frames" && i + 1 < argc)
      frames = std::atol(argv[++i]);
    else if (a == "--latency")
      latency = true;
    else if (a == "--spin-us" && i + 1 < argc)
      spin = argv[++i];
    else if (a == "--anticipate-us" && i + 1 < argc)
      anticipate = argv[++i];
    else if (a == "--threads" && i + 1 < argc)
      threads = argv[++i];
    else if (a == "--queue" && i + 1 < argc)
      queue = argv[++i];
    else if (a == "--no-accounting")
      accounting = false;
    else if (a == "--image")
      image = true;
    else {
      std::fprintf(stderr, "usage: chain_bench --executor E --k K --frames N [--latency]\n");
      return 2;
    }
  }
  std::string tuning = (spin.empty() ? "" : R"(, "spin_us": )" + spin) +
                       (anticipate.empty() ? "" : R"(, "anticipate_us": )" + anticipate) +
                       (threads.empty() ? "" : R"(, "threads": )" + threads);
  std::string g = R"({"name": "chain", "executor": {"kind": ")" + executor + "\"" + tuning +
                  R"(, "max_fps": )" + (latency ? "1000" : "0") + R"(}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": )" +
                  std::to_string(frames) + "}}";
  std::string prev = "src";
  // The last pass-through stands for the sink, so that the tap sees every hop.
  // --image: a real pipeline instead, gray -> blur -> otsu on every 640x480 frame.
  const char* ops[] = {"gray", "blur", "otsu"};
  int stages = image ? 3 : k + 1;
  for (int i = 1; i <= stages; ++i) {
    std::string id = "p" + std::to_string(i);
    g += R"(, {"id": ")" + id + R"(", "type": ")" + (image ? "test_cv" : "test_pass") +
         R"(", "inputs": {"image": {"from": ")" + prev + R"(.image", "queue": )" + queue + "}}" +
         (image ? std::string(R"(, "params": {"op": ")") + ops[i - 1] + "\"}" : std::string()) +
         "}";
    prev = id;
  }
  g += "]}";
  try {
    auto registry = std::make_shared<kestrel::Registry>();
    registry->load(kestrel::Registry::search_dirs({}));
    auto p = kestrel::Pipeline::from_decl(kestrel::parse_graph_text(g, "chain", "."), registry);
    kestrel::Histogram lat;
    if (latency) {
      // The first 10% of frames warm caches and threads up; GStreamer's figures in
      // passthrough.sh skip their first 200 of 2000 buffers the same way.
      const std::uint64_t warmup = static_cast<std::uint64_t>(frames / 10);
      p->tap(prev + ".image", [&, warmup](const kestrel::Packet& pk) {
        if (pk.header.seq < warmup) return;
        lat.record(static_cast<std::uint64_t>(kestrel::now_ns() - pk.header.capture_ns));
      });
    }
    kestrel::RunOptions options;
    options.accounting = accounting;
    options.stats_interval_s = 0;
    kestrel::RunResult r = p->run(options);
    if (!r.ok) {
      std::fprintf(stderr, "%s\n", r.error.c_str());
      return 1;
    }
    const double hops = stages;
    if (latency) {
      std::printf("latency executor=%s k=%d frames=%ld p50_ns_per_hop=%.0f p99_ns_per_hop=%.0f\n",
                  executor.c_str(), k, frames, lat.quantile(0.5) / hops, lat.quantile(0.99) / hops);
    } else {
      std::printf(
          "throughput executor=%s k=%d frames=%ld accounting=%d ns_per_hop=%.1f "
          "ns_per_frame=%.0f\n",
          executor.c_str(), image ? 3 : k, frames, accounting ? 1 : 0,
          double(r.wall_ns) / (double(frames) * hops), double(r.wall_ns) / double(frames));
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "chain_bench: %s\n", e.what());
    return 1;
  }
  return 0;
}
