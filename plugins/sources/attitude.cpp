#include <algorithm>
#include <array>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/geometry.hpp>
#include <numbers>
#include <string>
#include <vector>

namespace {

namespace fs = std::filesystem;
// Names of their own: in a unity build this file shares a translation unit with others.
using kestrel::vision::kDeg;

// Wraps an angle into (-pi, pi].
double wrap_angle(double a) {
  constexpr double pi = std::numbers::pi;
  a = std::remainder(a, 2 * pi);
  return a <= -pi ? a + 2 * pi : a;
}

std::string trim_cell(std::string s) {
  auto blank = [](char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n'; };
  while (!s.empty() && blank(s.back())) s.pop_back();
  std::size_t b = 0;
  while (b < s.size() && blank(s[b])) ++b;
  s.erase(0, b);
  if (s.size() >= 2 && s.front() == '"' && s.back() == '"') s = s.substr(1, s.size() - 2);
  return s;
}

std::vector<std::string> split_row(const std::string& line) {
  std::vector<std::string> out;
  std::size_t start = 0;
  for (;;) {
    std::size_t comma = line.find(',', start);
    out.push_back(trim_cell(line.substr(start, comma - start)));
    if (comma == std::string::npos) return out;
    start = comma + 1;
  }
}

// Thesis ch. 3.3: the roll and pitch that erect the camera's image (eq. 3.7) come from the
// flight controller. This source replays them from a log, or makes them up, so that the
// erect and landmark_odometry nodes run without a vehicle (mavlink_in feeds them in flight).
class AttitudeSource final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Emits the vehicle's attitude (roll, pitch, yaw in rad, yaw in (-pi, pi]) per tick.\n"
        "mode csv: replays a log file `path` (comma separated; the first line that is not\n"
        "empty or a # comment names the columns). roll_column, pitch_column, yaw_column and\n"
        "time_column name the columns read (yaw_column \"\": yaw 0; time_column \"\": a\n"
        "row's time is its index / fps); angle_unit says deg or rad, time_unit the time\n"
        "column's unit. Without `resample` each tick emits the next row; with it, tick n\n"
        "emits the attitude at t0 + n / fps (t0: the first row's time), linear between the\n"
        "two rows around it (yaw along the shorter arc), and the stream ends after the last\n"
        "row's time. A cell that is not a number, a short row or a missing column fails at\n"
        "start, naming the file, line and column. mode synthetic: roll = amplitude_deg[0]\n"
        "sin(2 pi t / period_s[0] + phase_deg[0]), pitch likewise with [1], yaw = yaw_deg +\n"
        "yaw_rate_dps t, at t = n / fps for tick n whatever the executor's pacing, so runs\n"
        "repeat. Ends after `count` ticks (csv: 0 = every row; synthetic: 0 = never). The\n"
        "packet's capture time stays the tick's (steady clock, for latency), as in the other\n"
        "synthetic sources; the sample's own time is the metric time_s. Metrics: time_s,\n"
        "rows (csv).\n"
        "  {\"id\": \"imu\", \"type\": \"attitude\", \"params\": {\"mode\": \"csv\",\n"
        "   \"path\": \"logs/att.csv\", \"time_column\": \"TimeUS\", \"time_unit\": \"us\",\n"
        "   \"roll_column\": \"Roll\", \"pitch_column\": \"Pitch\", \"yaw_column\": \"Yaw\"}}");
    s.output<kestrel::Attitude>("attitude").doc("roll, pitch, yaw of the vehicle, rad");
    s.param("mode", "synthetic", "replay a log or make the attitude up")
        .choices({"csv", "synthetic"});
    s.param<fs::path>("path", fs::path(), "csv: the log file").existing_file();
    s.param("time_column", "time", "csv: column of the sample time; \"\": none");
    s.param("roll_column", "roll", "csv: column of the roll");
    s.param("pitch_column", "pitch", "csv: column of the pitch");
    s.param("yaw_column", "yaw", "csv: column of the yaw; \"\": none (yaw 0)");
    s.param("angle_unit", "deg", "csv: unit of the angle columns").choices({"deg", "rad"});
    s.param("time_unit", "s", "csv: unit of the time column").choices({"s", "ms", "us", "ns"});
    s.param<bool>("resample", false, "csv: tick n at t0 + n / fps (linear) instead of row n");
    s.param<double>("fps", 30.0, "ticks per second of simulated or resampled time")
        .range(0.01, 10000);
    s.param<std::int64_t>("count", 0, "ticks before end of stream; 0: csv every row, else never")
        .range(0, 1e12);
    s.param<std::vector<double>>("amplitude_deg", {10.0, 8.0}, "synthetic: [roll, pitch] swing")
        .range(0, 89);
    s.param<std::vector<double>>("period_s", {4.0, 6.0}, "synthetic: [roll, pitch] periods")
        .range(0.01, 1e5);
    s.param<std::vector<double>>("phase_deg", {0.0, 90.0}, "synthetic: [roll, pitch] phases")
        .range(-360, 360);
    s.param<double>("yaw_deg", 0.0, "synthetic: yaw at t = 0").range(-360, 360);
    s.param<double>("yaw_rate_dps", 0.0, "synthetic: yaw rate, deg/s").range(-1000, 1000);
    s.rule("mode csv reads a file: path is set", {"mode", "path"}, [](const kestrel::Params& p) {
      return p.get<std::string>("mode") != "csv" || !p.get<fs::path>("path").empty();
    });
    s.rule("mode csv reads roll and pitch: roll_column and pitch_column are set",
           {"mode", "roll_column", "pitch_column"}, [](const kestrel::Params& p) {
             return p.get<std::string>("mode") != "csv" ||
                    (!p.get<std::string>("roll_column").empty() &&
                     !p.get<std::string>("pitch_column").empty());
           });
    s.rule("resample needs time: time_column is set", {"resample", "time_column"},
           [](const kestrel::Params& p) {
             return !p.get<bool>("resample") || !p.get<std::string>("time_column").empty();
           });
  }

  void configure(const kestrel::Params& p) override {
    csv_ = p.get<std::string>("mode") == "csv";
    path_ = p.get<fs::path>("path");
    columns_ = {p.get<std::string>("time_column"), p.get<std::string>("roll_column"),
                p.get<std::string>("pitch_column"), p.get<std::string>("yaw_column")};
    angle_scale_ = p.get<std::string>("angle_unit") == "deg" ? kDeg : 1.0;
    const std::string tu = p.get<std::string>("time_unit");
    time_scale_ = tu == "s" ? 1.0 : tu == "ms" ? 1e-3 : tu == "us" ? 1e-6 : 1e-9;
    resample_ = p.get<bool>("resample");
    dt_ = 1.0 / p.get<double>("fps");
    count_ = p.get<std::int64_t>("count");
    for (const char* name : {"amplitude_deg", "period_s", "phase_deg"}) {
      if (p.get<std::vector<double>>(name).size() != 2) {
        throw kestrel::Error(kestrel::ErrorCode::kParam,
                             std::string(name) + " takes [roll, pitch], got " +
                                 std::to_string(p.get<std::vector<double>>(name).size()) +
                                 " values");
      }
    }
    auto amp = p.get<std::vector<double>>("amplitude_deg");
    auto period = p.get<std::vector<double>>("period_s");
    auto phase = p.get<std::vector<double>>("phase_deg");
    for (int i = 0; i < 2; ++i) {
      amplitude_[i] = amp[i] * kDeg;
      omega_[i] = 2 * std::numbers::pi / period[i];
      phase_[i] = phase[i] * kDeg;
    }
    yaw0_ = p.get<double>("yaw_deg") * kDeg;
    yaw_rate_ = p.get<double>("yaw_rate_dps") * kDeg;
  }

  void start() override {
    if (csv_) load();
  }

  void process(kestrel::Context& ctx) override {
    const std::uint64_t n = ctx.header().seq;
    if (count_ > 0 && n >= std::uint64_t(count_)) return ctx.end_of_stream();
    Row r;
    if (!csv_) {
      r.t = double(n) * dt_;
      r.roll = amplitude_[0] * std::sin(omega_[0] * r.t + phase_[0]);
      r.pitch = amplitude_[1] * std::sin(omega_[1] * r.t + phase_[1]);
      r.yaw = wrap_angle(yaw0_ + yaw_rate_ * r.t);
    } else if (!resample_) {
      if (n >= rows_.size()) return ctx.end_of_stream();
      r = rows_[n];
    } else {
      const double t = rows_.front().t + double(n) * dt_;
      // Rows are checked increasing in time at load: the pair around t only moves on.
      while (next_ + 1 < rows_.size() && rows_[next_ + 1].t < t) ++next_;
      // A tick that lands on the last row within rounding still takes it.
      if (next_ + 1 >= rows_.size() && t > rows_.back().t + 1e-6 * dt_) {
        return ctx.end_of_stream();
      }
      r = interpolate(t);
    }
    if (csv_ && n == 0) ctx.metric("rows", rows_.size());
    ctx.metric("time_s", r.t);
    ctx.emit("attitude", kestrel::Attitude{r.roll, r.pitch, r.yaw});
  }

 private:
  struct Row {
    double t = 0, roll = 0, pitch = 0, yaw = 0;
  };

  // The attitude at t, between rows_[next_] and rows_[next_ + 1] (or the last row alone).
  Row interpolate(double t) const {
    const Row& a = rows_[next_];
    if (next_ + 1 >= rows_.size() || t <= a.t) return a;
    const Row& b = rows_[next_ + 1];
    const double w = std::min(1.0, (t - a.t) / (b.t - a.t));
    return {t, a.roll + w * (b.roll - a.roll), a.pitch + w * (b.pitch - a.pitch),
            wrap_angle(a.yaw + w * wrap_angle(b.yaw - a.yaw))};
  }

  // `what` goes after "'FILE' line N": ": ..." or ", column C ...".
  [[noreturn]] void fail(std::size_t line, const std::string& what) const {
    throw kestrel::Error(kestrel::ErrorCode::kIo,
                         "'" + path_.string() + "' line " + std::to_string(line) + what);
  }

  void load() {
    std::ifstream in(path_);
    if (!in) throw kestrel::Error(kestrel::ErrorCode::kIo, "cannot open '" + path_.string() + "'");
    rows_.clear();
    next_ = 0;
    std::string text;
    std::size_t line = 0;
    std::vector<std::string> header;
    // Where each of time, roll, pitch, yaw is in a row; -1: not read.
    int at[4] = {-1, -1, -1, -1};
    std::size_t needed = 0;  // fields a row must have
    while (std::getline(in, text)) {
      ++line;
      const std::string t = trim_cell(text);
      if (t.empty() || t[0] == '#') continue;
      std::vector<std::string> fields = split_row(text);
      if (header.empty()) {
        header = std::move(fields);
        for (int c = 0; c < 4; ++c) {
          if (columns_[c].empty()) continue;
          auto it = std::find(header.begin(), header.end(), columns_[c]);
          if (it == header.end()) {
            std::string names;
            for (const auto& h : header) names += (names.empty() ? "" : ", ") + h;
            fail(line, ": no column '" + columns_[c] + "' (" + kRoles[c] +
                           "_column) in the header; its columns: " + names);
          }
          at[c] = int(it - header.begin());
          needed = std::max(needed, std::size_t(at[c]) + 1);
        }
        continue;
      }
      if (fields.size() < needed) {
        fail(line, ": has " + std::to_string(fields.size()) + " fields, the header " +
                       std::to_string(header.size()));
      }
      double v[4] = {double(rows_.size()) * dt_, 0, 0, 0};
      for (int c = 0; c < 4; ++c) {
        if (at[c] < 0) continue;
        const std::string& cell = fields[std::size_t(at[c])];
        char* end = nullptr;
        v[c] = std::strtod(cell.c_str(), &end);
        if (cell.empty() || *end != '\0' || !std::isfinite(v[c])) {
          fail(line, ", column " + std::to_string(at[c] + 1) + " ('" + columns_[c] + "'): '" +
                         cell + "' is not a number");
        }
      }
      Row r;
      r.t = at[0] >= 0 ? v[0] * time_scale_ : v[0];
      r.roll = v[1] * angle_scale_;
      r.pitch = v[2] * angle_scale_;
      r.yaw = wrap_angle(v[3] * angle_scale_);
      if (resample_ && !rows_.empty() && r.t <= rows_.back().t) {
        fail(line, ", column " + std::to_string(at[0] + 1) + " ('" + columns_[0] + "'): time '" +
                       fields[std::size_t(at[0])] +
                       "' is not after the row before's; resample needs increasing times");
      }
      rows_.push_back(r);
    }
    const std::string file = "'" + path_.string() + "'";
    if (header.empty()) {
      throw kestrel::Error(kestrel::ErrorCode::kIo,
                           file + ": no header line (the file is empty or all comments)");
    }
    if (rows_.empty()) {
      throw kestrel::Error(kestrel::ErrorCode::kIo, file + ": no rows after the header");
    }
  }

  static constexpr const char* kRoles[4] = {"time", "roll", "pitch", "yaw"};
  bool csv_ = false, resample_ = false;
  fs::path path_;
  std::array<std::string, 4> columns_;  // time, roll, pitch, yaw
  double angle_scale_ = kDeg, time_scale_ = 1, dt_ = 1.0 / 30;
  std::int64_t count_ = 0;
  double amplitude_[2] = {0, 0}, omega_[2] = {1, 1}, phase_[2] = {0, 0};
  double yaw0_ = 0, yaw_rate_ = 0;
  std::vector<Row> rows_;
  std::size_t next_ = 0;
};

}  // namespace

KESTREL_NODE(AttitudeSource, "attitude");
