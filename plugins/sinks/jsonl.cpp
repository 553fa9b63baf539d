#include <cerrno>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/atomic_file.hpp>
#include <kestrel/vision/types.hpp>
#include <optional>

namespace {

namespace fs = std::filesystem;
using nlohmann::json;

json box(const cv::Rect2f& r) { return {r.x, r.y, r.width, r.height}; }
json box(const cv::Rect& r) { return {r.x, r.y, r.width, r.height}; }
json size(cv::Size s) { return {s.width, s.height}; }

// One JSON line per packet, whatever it carries: a flight log that jq, pandas or a plot
// script reads directly.
class Jsonl final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Writes one JSON line per packet: {\"seq\", \"capture_ns\", \"type\", \"value\"}. The\n"
        "built-in and vision payloads are written field by field (images by size and\n"
        "encoding, feature values only with `values`); a payload type it does not know is\n"
        "written with its type name and \"value\": null. `file` empty: standard output.\n"
        "The file is written beside its name and renamed into place when the run ends well;\n"
        "a failed write or a failed run leaves an earlier `file` as it was.\n"
        "  {\"id\": \"log\", \"type\": \"jsonl\", \"inputs\": {\"in\": \"cmd.velocity\"},\n"
        "   \"params\": {\"file\": \"../data/velocity.jsonl\"}}");
    s.input_any("in").doc("any payload type");
    s.param<fs::path>("file", fs::path(), "output file (replaced); empty: stdout");
    s.param<bool>("values", false, "include feature vectors' values");
    s.param<bool>("flush", false, "flush after every line");
  }
  void configure(const kestrel::Params& p) override {
    file_ = p.get<fs::path>("file");
    values_ = p.get<bool>("values");
    flush_ = p.get<bool>("flush");
  }
  void start() override {
    if (!file_.empty()) out_.emplace(file_);
  }
  void process(kestrel::Context& ctx) override {
    const kestrel::Packet& p = ctx.packet("in");
    json line = {{"seq", p.header.seq},
                 {"capture_ns", p.header.capture_ns},
                 {"type", std::string(p.type)},
                 {"value", encode(p)}};
    std::string text = line.dump() + '\n';
    if (out_) {
      out_->write(text);
      if (flush_) out_->flush();
      return;
    }
    if (std::fwrite(text.data(), 1, text.size(), stdout) != text.size() ||
        (flush_ && std::fflush(stdout) != 0)) {
      throw kestrel::Error(kestrel::ErrorCode::kIo,
                           std::string("cannot write to standard output: ") + std::strerror(errno));
    }
  }
  void stop() override {
    if (!out_) {
      if (std::fflush(stdout) != 0) {
        throw kestrel::Error(kestrel::ErrorCode::kIo, std::string("cannot write to standard "
                                                                  "output: ") +
                                                          std::strerror(errno));
      }
      return;
    }
    kestrel::vision::finish_run_file(*out_, context().run_failed(), context().log(), file_);
    out_.reset();
  }

 private:
  json features(const std::vector<kestrel::Features>& items) const {
    json out = json::array();
    for (const auto& f : items) {
      json j = {{"size", f.values.size()}, {"roi", box(f.roi)}, {"label", f.label}};
      if (values_)
        j["values"] = std::vector<float>(f.values.data(), f.values.data() + f.values.size());
      out.push_back(j);
    }
    return out;
  }
  json encode(const kestrel::Packet& p) const {
    using namespace kestrel;
    if (auto v = p.as<Image>()) {
      return {{"width", v->mat.cols}, {"height", v->mat.rows}, {"encoding", v->encoding}};
    }
    if (auto v = p.as<Depth>()) return {{"width", v->metres.cols}, {"height", v->metres.rows}};
    if (auto v = p.as<Rois>()) {
      json boxes = json::array();
      for (const auto& b : v->boxes) boxes.push_back(box(b));
      return {{"boxes", boxes}, {"frame_size", size(v->frame_size)}};
    }
    if (auto v = p.as<Features>()) return features({*v})[0];
    if (auto v = p.as<Detections>()) {
      json items = json::array();
      for (const auto& d : v->items) {
        items.push_back(
            {{"label", d.label}, {"name", d.name}, {"score", d.score}, {"box", box(d.box)}});
      }
      return {{"items", items}, {"frame_size", size(v->frame_size)}};
    }
    if (auto v = p.as<VelocitySetpoint>()) {
      return {{"vx", v->vx}, {"vy", v->vy}, {"vz", v->vz}, {"yaw_rate", v->yaw_rate}};
    }
    if (auto v = p.as<Attitude>()) return {{"roll", v->roll}, {"pitch", v->pitch}, {"yaw", v->yaw}};
    if (auto v = p.as<Pose>()) {
      const auto& q = v->orientation;
      return {{"position", {v->position.x(), v->position.y(), v->position.z()}},
              {"orientation", {q.w(), q.x(), q.y(), q.z()}}};
    }
    if (auto v = p.as<vision::Label>()) return {{"id", v->id}, {"name", v->name}};
    if (auto v = p.as<vision::FeatureSet>()) {
      return {{"items", features(v->items)}, {"frame_size", size(v->frame_size)}};
    }
    if (auto v = p.as<vision::Patches>()) {
      json rois = json::array();
      for (const auto& r : v->rois) rois.push_back(box(r));
      return {{"rois", rois}, {"encoding", v->encoding}, {"frame_size", size(v->frame_size)}};
    }
    if (auto v = p.as<vision::Classes>()) {
      json items = json::array();
      for (const auto& c : v->items) {
        items.push_back({{"label", c.label},
                         {"name", c.name},
                         {"distance", c.distance},
                         {"mu", c.mu},
                         {"roi", box(c.roi)},
                         {"shape", box(c.shape)}});
      }
      return {{"items", items}, {"frame_size", size(v->frame_size)}};
    }
    return nullptr;
  }

  fs::path file_;
  bool values_ = false, flush_ = false;
  std::optional<kestrel::vision::AtomicFile> out_;
};

}  // namespace

KESTREL_NODE(Jsonl, "jsonl");
