// What the scoring sinks (track_score, flight_score) share: their metrics as a fixed list of
// numbers, published every frame and logged as one JSON line when the run ends.
#pragma once

#include <array>
#include <kestrel/context.hpp>
#include <nlohmann/json.hpp>

namespace kestrel::vision {

/// One metric of a score. A number only, so building a list of them allocates nothing and
/// publishing them every frame costs no allocation either.
struct ScoreMetric {
  const char* name;
  nlohmann::json value;
};

/// Publishes each metric of `list` on `ctx`.
template <std::size_t N>
void publish_scores(Context& ctx, std::array<ScoreMetric, N> list) {
  for (ScoreMetric& m : list) ctx.metric(m.name, std::move(m.value));
}

/// Logs `list` at info level as one JSON object.
template <std::size_t N>
void log_scores(const Context& ctx, const std::array<ScoreMetric, N>& list) {
  nlohmann::json summary;
  for (const ScoreMetric& m : list) summary[m.name] = m.value;
  ctx.log().info(summary.dump());
}

}  // namespace kestrel::vision
