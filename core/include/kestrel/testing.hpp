// A single-node test harness: construct one node with params, push packets into its inputs,
// run its lifecycle, read what it emitted. Kestrel's own plugin tests use it; so can yours.
//
// @code
// kestrel::testing::Harness h("gray_slice", {{"low", 10}, {"high", 90}}, {PLUGIN_DIR});
// h.input("image", kestrel::Image{frame, "mono8"});
// h.process();                                    // start() on the first call
// auto masks = h.outputs<kestrel::Image>("mask");  // everything emitted on "mask", in order
// @endcode
#pragma once

#include <cstdint>
#include <filesystem>
#include <memory>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "kestrel/api.hpp"
#include "kestrel/context.hpp"
#include "kestrel/packet.hpp"
#include "kestrel/registry.hpp"

namespace kestrel::testing {

class KESTREL_API Harness {
 public:
  /// Finds `type` in the plugins of `plugin_dirs` (and the usual search path), checks
  /// `params` as a graph would (Error on a bad one), constructs and configures the node.
  /// `params` null (what `{}` makes) means no params, like an empty object. Give plugin
  /// folders as absolute paths (a test runs in ctest's folder, not the source tree): for
  /// example a compile definition from CMake, `PLUGIN_DIR="$<TARGET_FILE_DIR:my_plugin>"`.
  Harness(const std::string& type, const nlohmann::json& params = nlohmann::json::object(),
          const std::vector<std::string>& plugin_dirs = {});
  ~Harness();
  Harness(const Harness&) = delete;
  Harness& operator=(const Harness&) = delete;

  /// Stages `value` on input `port` for the next process() call.
  template <class T>
  void input(const std::string& port, T value) {
    stage(port, std::make_shared<const T>(std::move(value)), type_name<T>());
  }
  /// Calls start() (first time only) and process() once with the staged inputs; the header
  /// is {seq, capture_ns} with seq counting calls from 0 unless set_header() said otherwise.
  /// Rethrows what the node throws.
  void process();
  /// The header of the next call.
  void set_header(PacketHeader h);
  /// Context::queued() of the next call: as if `n` input sets waited behind it (0 otherwise).
  void set_queued(std::size_t n);
  /// Marks output `port` as read by nobody (Context::connected() false), as in a graph that
  /// leaves it unwired; every output is connected otherwise. Call before the first process().
  void unwire(const std::string& port);
  /// Calls stop() if the node was started. `run_failed`: as when another node failed the run
  /// (Context::run_failed() true in stop), so a writer must discard rather than commit.
  void stop(bool run_failed = false);

  /// Every payload emitted so far on output `port`, in order.
  template <class T>
  std::vector<std::shared_ptr<const T>> outputs(const std::string& port) const {
    std::vector<std::shared_ptr<const T>> out;
    for (const Packet& p : packets(port)) {
      if (auto v = p.as<T>()) out.push_back(v);
    }
    return out;
  }
  /// Every packet emitted so far on output `port`, headers included.
  std::vector<Packet> packets(const std::string& port) const;
  /// Whether the node asked for end of stream (sources).
  bool ended() const;
  /// Metrics the node published.
  nlohmann::json metrics() const;
  Node& node();

 private:
  void stage(const std::string& port, std::shared_ptr<const void> payload, std::string_view type);
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace kestrel::testing
