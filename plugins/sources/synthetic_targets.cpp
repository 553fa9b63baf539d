#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/span.hpp>
#include <kestrel/vision/target_scene.hpp>
#include <kestrel/vision/types.hpp>
#include <memory>

namespace {

using kestrel::vision::span;

// Thesis §2.4's inputs, made up: circular targets (rotated and tilted, so ellipses) among
// patterns a circle detector also takes, with their boxes as truth; or labelled 28x28 patches
// (Table 2.7's data set) to train and test a target / other classifier.
class SyntheticTargets final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Synthetic scenes of circular targets among look-alikes, from a seed.\n"
        "Targets: rings, bull's-eyes, filled discs. Look-alikes: a ring with a bar across,\n"
        "a disc with a wedge cut out, a ring with a gap (Landolt C), squares (filled or\n"
        "outlined), blobs of bold letters. Each object is drawn at a radius in radius_px,\n"
        "rotated and tilted by up to tilt_max_deg (an ellipse of aspect cos(tilt)), darker or\n"
        "lighter than the ground under it, whole inside the frame, apart from the others.\n"
        "Ground: smooth blotches and grain fixed per seed, at a random offset per frame, a\n"
        "brightness gradient, faint strokes and blobs (clutter), sensor noise.\n"
        "mode frames: `image` (bgr8 or mono8, width x height), `truth` (the targets' boxes,\n"
        "label 0, name the shape), `decoys` (the look-alikes', label 1). Frame n depends only\n"
        "on (seed, n). mode patches: mono8 patch_size patches with `label` (other = 0,\n"
        "target = 1; exactly target_fraction of them target, interleaved), cut as a proposal\n"
        "box of side 2 r patch_margin around the object would be, its centre and radius off\n"
        "by up to patch_jitter of r; an `other` patch holds a look-alike (decoy_share of\n"
        "them) or plain ground; `truth` / `decoys` hold the object in the patch's canvas.\n"
        "  {\"id\": \"camera\", \"type\": \"synthetic_targets\",\n"
        "   \"params\": {\"seed\": 301, \"count\": 200, \"targets\": [1, 4]}}");
    s.output<kestrel::Image>("image")
        .encodings_from([](const kestrel::Params& p) {
          return std::vector<std::string>{patches(p) ? "mono8" : p.get<std::string>("encoding")};
        })
        .size_from([](const kestrel::Params& p) {
          if (patches(p)) return std::pair{p.get<int>("patch_size"), p.get<int>("patch_size")};
          return std::pair{p.get<int>("width"), p.get<int>("height")};
        })
        .doc("a bgr8 / mono8 frame, or a mono8 patch");
    s.output<kestrel::Detections>("truth").doc("the targets: box, label 0, name the shape");
    s.output<kestrel::Detections>("decoys").doc("the look-alikes: box, label 1, name the shape");
    s.output<kestrel::vision::Label>("label").doc("patches mode: other (0) or target (1)");
    s.param("mode", "frames", "frames or labelled patches").choices({"frames", "patches"});
    s.param<std::int64_t>("count", 0, "ticks before end of stream; 0: endless").range(0, 1e12);
    s.param<std::int64_t>("seed", 1, "seed of the ground and of every frame").range(0, 1e15);
    s.param<int>("width", 640, "frame width, pixels").range(64, 4096);
    s.param<int>("height", 480, "frame height, pixels").range(64, 4096);
    s.param("encoding", "bgr8", "frames mode: pixel format").choices({"bgr8", "mono8"});
    s.param<std::vector<double>>("targets", {1, 4}, "[min, max] targets in a frame").range(0, 200);
    s.param<std::vector<double>>("decoys", {2, 6}, "[min, max] look-alikes in a frame")
        .range(0, 200);
    s.param<std::vector<double>>("radius_px", {14, 44}, "[min, max] object radius, pixels")
        .range(3, 1000);
    s.param<double>("tilt_max_deg", 40, "largest tilt: aspect down to its cosine").range(0, 75);
    s.param<int>("clutter", 8, "most faint strokes and blobs on the ground").range(0, 200);
    s.param<double>("noise_sigma", 4.0, "sensor noise, gray levels").range(0, 50);
    s.param<double>("lighting", 0.2, "brightness change across a frame, relative").range(0, 0.8);
    s.param<int>("patch_size", 28, "patches mode: side, pixels (Table 2.6: 28)").range(8, 256);
    s.param<double>("patch_margin", 1.0, "patches mode: box side / object diameter")
        .range(0.5, 3);
    s.param<double>("patch_jitter", 0.12, "patches mode: centre and radius error / radius")
        .range(0, 0.5);
    s.param<double>("decoy_share", 0.75, "patches mode: other patches on a look-alike")
        .range(0, 1);
    s.param<double>("target_fraction", 0.5, "patches mode: share of target patches").range(0, 1);
  }

  void configure(const kestrel::Params& p) override {
    patches_ = patches(p);
    count_ = p.get<std::int64_t>("count");
    bgr_ = p.get<std::string>("encoding") == "bgr8";
    auto& s = settings_;
    s.seed = std::uint64_t(p.get<std::int64_t>("seed"));
    s.size = {p.get<int>("width"), p.get<int>("height")};
    const auto [tmin, tmax] = span(p, "targets", true);
    const auto [dmin, dmax] = span(p, "decoys", true);
    s.targets_min = int(tmin);
    s.targets_max = int(tmax);
    s.decoys_min = int(dmin);
    s.decoys_max = int(dmax);
    std::tie(s.radius_min, s.radius_max) = span(p, "radius_px");
    s.tilt_max_deg = p.get<double>("tilt_max_deg");
    s.clutter = p.get<int>("clutter");
    s.noise_sigma = p.get<double>("noise_sigma");
    s.lighting = p.get<double>("lighting");
    patch_.size = p.get<int>("patch_size");
    patch_.margin = p.get<double>("patch_margin");
    patch_.jitter = p.get<double>("patch_jitter");
    patch_.decoy_share = p.get<double>("decoy_share");
    target_fraction_ = p.get<double>("target_fraction");
  }

  void start() override { scene_ = std::make_unique<kestrel::vision::TargetScene>(settings_); }

  void process(kestrel::Context& ctx) override {
    const std::uint64_t n = ctx.header().seq;
    if (count_ > 0 && n >= std::uint64_t(count_)) return ctx.end_of_stream();
    auto image = ctx.reuse<kestrel::Image>("image");
    frame_.image = image->mat;  // rendered into the pooled image's block
    bool target = false;
    if (patches_) {
      // Exactly target_fraction of every run of patches, spread evenly.
      target = std::floor(double(n + 1) * target_fraction_) > std::floor(double(n) * target_fraction_);
      scene_->patch(n, target, patch_, frame_);
    } else {
      scene_->frame(n, bgr_, frame_);
    }
    image->mat = std::move(frame_.image);
    image->encoding = patches_ || !bgr_ ? "mono8" : "bgr8";
    auto truth = ctx.reuse<kestrel::Detections>("truth");
    auto decoys = ctx.reuse<kestrel::Detections>("decoys");
    truth->items.clear();
    decoys->items.clear();
    truth->frame_size = decoys->frame_size = patches_ ? cv::Size() : settings_.size;
    for (const auto& o : frame_.objects) {
      const bool t = kestrel::vision::is_target(o.shape);
      kestrel::Detection d;
      d.label = t ? 0 : 1;
      d.name = kestrel::vision::shape_name(o.shape);
      d.score = 1;
      d.box = o.box;
      (t ? truth : decoys)->items.push_back(std::move(d));
    }
    ctx.emit("image", std::move(image));
    ctx.emit("truth", std::move(truth));
    ctx.emit("decoys", std::move(decoys));
    if (patches_) {
      // Label ids index the sorted class names: other 0, target 1.
      ctx.emit("label", kestrel::vision::Label{target ? 1 : 0, target ? "target" : "other"});
    }
  }

 private:
  static bool patches(const kestrel::Params& p) { return p.get<std::string>("mode") == "patches"; }

  bool patches_ = false, bgr_ = true;
  std::int64_t count_ = 0;
  double target_fraction_ = 0.5;
  kestrel::vision::TargetSceneSettings settings_;
  kestrel::vision::TargetPatchSettings patch_;
  std::unique_ptr<kestrel::vision::TargetScene> scene_;
  kestrel::vision::TargetFrame frame_;  // a source's calls never overlap: a member will do
};

}  // namespace

KESTREL_NODE(SyntheticTargets, "synthetic_targets");
