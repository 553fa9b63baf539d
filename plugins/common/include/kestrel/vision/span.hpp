// A [min, max] pair param, as sources take counts and sizes drawn per frame.
#pragma once

#include <cmath>
#include <kestrel/error.hpp>
#include <kestrel/params.hpp>
#include <string>
#include <utility>
#include <vector>

namespace kestrel::vision {

/// The param `name` as [min, max]: two numbers with min <= max (whole numbers with `whole`),
/// else an Error naming the param and what it got.
inline std::pair<double, double> span(const kestrel::Params& p, const char* name,
                                      bool whole = false) {
  auto v = p.get<std::vector<double>>(name);
  const bool ok = v.size() == 2 && v[0] <= v[1] &&
                  (!whole || (v[0] == std::floor(v[0]) && v[1] == std::floor(v[1])));
  if (!ok) {
    throw kestrel::Error(kestrel::ErrorCode::kParam,
                         std::string(name) + " takes [min, max] with min <= max" +
                             (whole ? ", whole numbers" : "") + ", got " +
                             nlohmann::json(v).dump());
  }
  return {v[0], v[1]};
}

}  // namespace kestrel::vision
