// Concrete surfaces with cracks and crack-like distractors: the scene behind the
// synthetic_crack source, kept here so tests and benchmarks can render the same frames
// without the framework. Thesis §2.3: cracks are continuous dark lines without a preferred
// direction; stains, joints, shadows and scratches are what a plain threshold also takes.
#pragma once

#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

namespace kestrel::vision {

class SplitMix64;

/// What a scene draws. Counts are per frame: each frame draws a uniform number in
/// [min, max] of cracks and in [0, N] of each distractor kind.
struct CrackSceneSettings {
  cv::Size size{640, 480};       ///< frame size; the texture is a little larger
  std::uint64_t seed = 1;        ///< texture, and with the frame index, everything else
  int cracks_min = 0;            ///< fewest cracks in a frame
  int cracks_max = 3;            ///< most cracks in a frame
  double crack_width_min = 1.0;  ///< pixels
  double crack_width_max = 6.0;  ///< pixels
  double branch_rate = 1.0;      ///< mean branches per crack
  int stains = 2;                ///< dark soft blobs
  int joints = 1;                ///< straight dark lines of uniform width and darkness
  int shadows = 1;               ///< large soft dark gradients
  int scratches = 3;             ///< thin straight light or faint lines
  double noise_sigma = 4.0;      ///< sensor noise, gray levels
  double lighting = 0.2;         ///< brightness gradient across the frame, relative
};

/// How patches are cut (mode patches of the source).
struct CrackPatchSettings {
  int size = 64;                  ///< side, pixels
  double jitter_px = 6.0;         ///< largest offset of a crack from the centre, per axis
  double distractor_share = 0.6;  ///< share of no_crack patches centred on a distractor
  bool augment = true;            ///< rotation, flip, scale, brightness, contrast, noise
};

/// One rendered frame or patch: the image (mono8 or bgr8) and two mono8 masks (0 / 255) of
/// its size: the crack pixels and the distractor pixels (disjoint from the crack pixels).
struct CrackFrame {
  cv::Mat image, truth, distractors;
  int cracks = 0;             ///< cracks drawn (branches not counted)
  int distractors_drawn = 0;  ///< distractor objects drawn (any kind)
};

/// A seeded concrete surface. Rendering reuses member buffers: one scene per thread.
class CrackScene {
 public:
  /// Builds the texture (multi-scale grain, aggregate, pores) and a noise field from
  /// `settings.seed`; what frames draw comes from the seed and the frame index.
  explicit CrackScene(const CrackSceneSettings& settings);

  /// Frame `index` of the seed: the same pixels for the same (seed, index), whatever was
  /// rendered before. `out`'s Mats are written in place when they already have the size and
  /// type, so they must share their pixels with nothing that is still read.
  void frame(std::uint64_t index, bool bgr, CrackFrame& out);

  /// Patch `index` (mono8, `p.size` square): with `crack`, a crack passes within
  /// p.jitter_px of the centre; without, plain concrete or (p.distractor_share of them) a
  /// distractor near the centre. The masks are the patch's.
  void patch(std::uint64_t index, bool crack, const CrackPatchSettings& p, CrackFrame& out);

  const CrackSceneSettings& settings() const { return s_; }

 private:
  struct Layers;
  /// Clears the layers, `truth` and `distractors` for a render of `size` (a patch canvas with
  /// `patch`), and returns what draws into them with `r`.
  Layers begin(SplitMix64& r, cv::Size size, cv::Mat& truth, cv::Mat& distractors, bool patch);
  void compose(cv::Size size, cv::Point texture_at, cv::Point noise_at, double gain,
               cv::Vec2d slope, double noise_sigma, bool bgr, cv::Mat& image);

  CrackSceneSettings s_;
  cv::Mat texture_;  // CV_32F gray levels: the frame plus a margin each side, 512 square at least
  cv::Mat noise_;    // CV_32F unit normal, the texture's size
  // Per render: darkening (0..255 of the pixel), lightening, shade multiplier, a patch
  // canvas's masks, a stain's buffers, the patch canvas, a bgr frame's gray, patch noise.
  cv::Mat dark_, light_, shade_, truth_, distractors_, blob_, stain_, canvas_, gray_;
  cv::Mat patch_noise_;
  std::vector<float> row_;
  bool shaded_ = false;
};

}  // namespace kestrel::vision
