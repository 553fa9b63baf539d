#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/crack_scene.hpp>
#include <kestrel/vision/span.hpp>
#include <kestrel/vision/types.hpp>
#include <memory>

namespace {

using kestrel::ErrorCode;

using kestrel::vision::span;

// Thesis §2.3's inputs, made up: concrete with cracks and with what a threshold mistakes for
// cracks, and the pixel truth to score a segmentation against; or labelled 64x64 patches
// (Table 2.3) to train and test a crack / no-crack classifier.
class SyntheticCrack final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Synthetic concrete surface with cracks and crack-like distractors, from a seed.\n"
        "Texture: multi-scale grain, aggregate, pores (fixed per seed, taken at a random\n"
        "offset per frame), a brightness gradient, sensor noise. Cracks: random walks that\n"
        "meander, with width (crack_width_px) and darkness drifting along them, thinning at\n"
        "the tips, with branches; cracks_per_frame [min, max] per frame (0: frames without).\n"
        "Distractors, up to the given count of each per frame: stains (soft dark blobs),\n"
        "joints (straight lines of uniform width and darkness, parallel or square), shadows\n"
        "(soft half-planes or ellipses), scratches (thin straight lines, light or faint).\n"
        "mode frames: `image` (bgr8 or mono8, width x height), `truth` (mono8, 255 = crack),\n"
        "`distractors` (mono8, 255 = distractor pixel: stain darker than 40% of its peak,\n"
        "joint or scratch line, shadow at half depth or more; never a crack pixel). Frame n\n"
        "depends only on (seed, n). mode patches: mono8 patch_size patches with `label`\n"
        "(crack = 0, no_crack = 1; exactly crack_fraction of them crack, interleaved), and the\n"
        "patch's `truth` and `distractors`. A crack patch has a crack passing within\n"
        "patch_jitter_px (per axis, before augmentation) of the centre; a no_crack patch is\n"
        "plain concrete or, distractor_share of them, a distractor near the centre. With\n"
        "augment: a rotation, a 0.9-1.1 scale, a mirror, a 2 px shift, brightness and contrast\n"
        "and Gaussian noise (thesis Table 2.3).\n"
        "  {\"id\": \"camera\", \"type\": \"synthetic_crack\",\n"
        "   \"params\": {\"seed\": 301, \"count\": 200, \"cracks_per_frame\": [0, 3]}}");
    s.output<kestrel::Image>("image")
        .encodings_from([](const kestrel::Params& p) {
          return std::vector<std::string>{patches(p) ? "mono8" : p.get<std::string>("encoding")};
        })
        .size_from(size)
        .doc("a bgr8 / mono8 frame, or a mono8 patch");
    s.output<kestrel::Image>("truth").encodings({"mono8"}).size_from(size).doc(
        "mask of the crack pixels (255), the image's size");
    s.output<kestrel::Image>("distractors")
        .encodings({"mono8"})
        .size_from(size)
        .doc("mask of the distractor pixels (255), the image's size");
    s.output<kestrel::vision::Label>("label").doc("patches mode: crack (0) or no_crack (1)");
    s.param("mode", "frames", "frames or labelled patches").choices({"frames", "patches"});
    s.param<std::int64_t>("count", 0, "ticks before end of stream; 0: endless").range(0, 1e12);
    s.param<std::int64_t>("seed", 1, "seed of the texture and of every frame").range(0, 1e15);
    s.param<int>("width", 640, "frame width, pixels").range(32, 4096);
    s.param<int>("height", 480, "frame height, pixels").range(32, 4096);
    s.param("encoding", "bgr8", "frames mode: pixel format").choices({"bgr8", "mono8"});
    s.param<std::vector<double>>("cracks_per_frame", {0, 3}, "[min, max] cracks in a frame")
        .range(0, 50);
    s.param<std::vector<double>>("crack_width_px", {1, 6}, "[min, max] crack width, pixels")
        .range(1, 20);
    s.param<double>("branches", 1.0, "mean branches per crack").range(0, 10);
    s.param<int>("stains", 2, "most stains in a frame").range(0, 50);
    s.param<int>("joints", 1, "most joints in a frame").range(0, 20);
    s.param<int>("shadows", 1, "most shadows in a frame").range(0, 10);
    s.param<int>("scratches", 3, "most scratches in a frame").range(0, 50);
    s.param<double>("noise_sigma", 4.0, "sensor noise, gray levels").range(0, 50);
    s.param<double>("lighting", 0.2, "brightness change across a frame, relative").range(0, 0.8);
    s.param<int>("patch_size", 64, "patches mode: side, pixels").range(16, 256);
    s.param<double>("crack_fraction", 0.5, "patches mode: share of crack patches").range(0, 1);
    s.param<double>("distractor_share", 0.6, "patches mode: no_crack patches on a distractor")
        .range(0, 1);
    s.param<double>("patch_jitter_px", 6.0, "patches mode: largest crack offset from the centre")
        .range(0, 64);
    s.param<bool>("augment", true, "patches mode: rotate, mirror, scale, shift, brightness, noise");
    // The crack must pass well inside the patch, whatever the augmentation does to it.
    s.rule("patches mode: patch_jitter_px <= patch_size / 4",
           {"patch_jitter_px", "patch_size", "mode"}, [](const kestrel::Params& p) {
             return !patches(p) ||
                    p.get<double>("patch_jitter_px") <= p.get<int>("patch_size") / 4.0;
           });
  }

  void configure(const kestrel::Params& p) override {
    patches_ = p.get<std::string>("mode") == "patches";
    count_ = p.get<std::int64_t>("count");
    bgr_ = p.get<std::string>("encoding") == "bgr8";
    auto& s = settings_;
    s.seed = std::uint64_t(p.get<std::int64_t>("seed"));
    s.size = {p.get<int>("width"), p.get<int>("height")};
    auto [cmin, cmax] = span(p, "cracks_per_frame");
    if (cmin != std::floor(cmin) || cmax != std::floor(cmax)) {
      throw kestrel::Error(ErrorCode::kParam, "cracks_per_frame takes whole numbers");
    }
    s.cracks_min = int(cmin);
    s.cracks_max = int(cmax);
    std::tie(s.crack_width_min, s.crack_width_max) = span(p, "crack_width_px");
    s.branch_rate = p.get<double>("branches");
    s.stains = p.get<int>("stains");
    s.joints = p.get<int>("joints");
    s.shadows = p.get<int>("shadows");
    s.scratches = p.get<int>("scratches");
    s.noise_sigma = p.get<double>("noise_sigma");
    s.lighting = p.get<double>("lighting");
    patch_.size = p.get<int>("patch_size");
    patch_.jitter_px = p.get<double>("patch_jitter_px");
    patch_.distractor_share = p.get<double>("distractor_share");
    patch_.augment = p.get<bool>("augment");
    crack_fraction_ = p.get<double>("crack_fraction");
  }

  // The texture is built here, once per run (tens of ms), so frames cost only their drawing.
  void start() override { scene_ = std::make_unique<kestrel::vision::CrackScene>(settings_); }

  void process(kestrel::Context& ctx) override {
    const std::uint64_t n = ctx.header().seq;
    if (count_ > 0 && n >= std::uint64_t(count_)) return ctx.end_of_stream();
    auto image = ctx.reuse<kestrel::Image>("image");
    auto truth = ctx.reuse<kestrel::Image>("truth");
    auto distractors = ctx.reuse<kestrel::Image>("distractors");
    // Rendered into the pooled images' blocks (create() keeps a block of the right size).
    frame_.image = image->mat;
    frame_.truth = truth->mat;
    frame_.distractors = distractors->mat;
    bool crack = false;
    if (patches_) {
      // Exactly crack_fraction of every run of patches, spread evenly.
      crack = std::floor(double(n + 1) * crack_fraction_) > std::floor(double(n) * crack_fraction_);
      scene_->patch(n, crack, patch_, frame_);
    } else {
      scene_->frame(n, bgr_, frame_);
    }
    image->mat = std::move(frame_.image);
    truth->mat = std::move(frame_.truth);
    distractors->mat = std::move(frame_.distractors);
    image->encoding = patches_ || !bgr_ ? "mono8" : "bgr8";
    truth->encoding = distractors->encoding = "mono8";
    ctx.emit("image", std::move(image));
    ctx.emit("truth", std::move(truth));
    ctx.emit("distractors", std::move(distractors));
    if (patches_) {
      ctx.emit("label", kestrel::vision::Label{crack ? 0 : 1, crack ? "crack" : "no_crack"});
    }
  }

 private:
  static bool patches(const kestrel::Params& p) { return p.get<std::string>("mode") == "patches"; }
  // What the three images measure: a frame or a patch.
  static std::pair<int, int> size(const kestrel::Params& p) {
    if (patches(p)) return {p.get<int>("patch_size"), p.get<int>("patch_size")};
    return {p.get<int>("width"), p.get<int>("height")};
  }

  bool patches_ = false, bgr_ = true;
  std::int64_t count_ = 0;
  double crack_fraction_ = 0.5;
  kestrel::vision::CrackSceneSettings settings_;
  kestrel::vision::CrackPatchSettings patch_;
  std::unique_ptr<kestrel::vision::CrackScene> scene_;
  kestrel::vision::CrackFrame frame_;  // a source's calls never overlap: a member will do
};

}  // namespace

KESTREL_NODE(SyntheticCrack, "synthetic_crack");
