// Circular targets among look-alikes on a textured ground: the scene behind the
// synthetic_targets source, kept here so tests and benchmarks can render the same frames
// without the framework. Thesis §2.4: circular targets seen rotated and tilted (ellipses),
// told apart from similar patterns by a region proposal and a small CNN.
#pragma once

#include <cstdint>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace kestrel::vision {

class SplitMix64;

/// What a scene draws: the first three are targets, the rest look-alikes.
enum class TargetShape {
  kRing,      ///< an annulus
  kBullseye,  ///< a ring around a central dot
  kDisc,      ///< a filled disc
  kCrossed,   ///< a ring with a bar across: a "no entry" sign
  kPacman,    ///< a disc with a wedge cut out
  kLandolt,   ///< a ring with a gap (Landolt C)
  kSquare,    ///< a filled or outlined square
  kText,      ///< a blob of one to three bold letters
};
inline constexpr int kTargetShapes = 3;
inline constexpr int kShapes = 8;

/// "ring", "bullseye", "disc", "crossed", "pacman", "landolt", "square", "text".
const char* shape_name(TargetShape shape);
inline bool is_target(TargetShape shape) { return int(shape) < kTargetShapes; }

/// One drawn object: a shape of radius `radius` (pixels, before the tilt) seen at `angle`
/// (degrees) and tilted so that one axis shrinks to `aspect` of the other.
struct TargetObject {
  TargetShape shape = TargetShape::kDisc;
  cv::Point2f center;
  float radius = 0;
  float aspect = 1;  ///< minor / major axis, cos(tilt)
  float angle = 0;   ///< degrees, the major axis from the x axis
  cv::Rect2f box;    ///< bounding box of what was drawn, clipped to the frame
};

/// Counts are per frame: each frame draws a uniform number in [min, max] of each.
struct TargetSceneSettings {
  cv::Size size{640, 480};
  std::uint64_t seed = 1;
  int targets_min = 1, targets_max = 4;
  int decoys_min = 2, decoys_max = 6;
  double radius_min = 14, radius_max = 44;  ///< pixels
  double tilt_max_deg = 40;                 ///< aspect down to cos of this
  int clutter = 8;                          ///< most low-contrast background blobs and strokes
  double noise_sigma = 4.0;                 ///< sensor noise, gray levels
  double lighting = 0.2;                    ///< brightness change across a frame, relative
};

/// How training patches are cut: around one object (or plain ground) as a proposal box of
/// side 2 * radius * margin would be, jittered as a detector's estimate is.
struct TargetPatchSettings {
  int size = 28;                 ///< side of the patch, pixels
  double margin = 1.0;           ///< box side / object diameter
  double decoy_share = 0.75;     ///< of the non-target patches, those on a look-alike
  double jitter = 0.12;          ///< largest centre offset, and radius error, / radius
};

/// A rendered frame: the image (mono8 or bgr8) and every object drawn, targets first.
struct TargetFrame {
  cv::Mat image;
  std::vector<TargetObject> objects;
};

/// A seeded scene. Rendering reuses member buffers: one scene per thread.
class TargetScene {
 public:
  /// Builds the ground texture from `settings.seed`.
  explicit TargetScene(const TargetSceneSettings& settings);

  /// Frame `index` of the seed: the same pixels for the same (seed, index). `out.image` is
  /// written in place when it has the size and type already.
  void frame(std::uint64_t index, bool bgr, TargetFrame& out);

  /// Patch `index` (mono8, `p.size` square): with `target`, one of the target shapes in the
  /// middle; without, a look-alike (p.decoy_share of them) or plain ground. `out.objects`
  /// holds the object drawn, if any, in the canvas the patch was cut from.
  void patch(std::uint64_t index, bool target, const TargetPatchSettings& p, TargetFrame& out);

  const TargetSceneSettings& settings() const { return s_; }

 private:
  void ground(std::uint64_t seed, cv::Size size, cv::Mat& out);
  void add_noise(SplitMix64& r, cv::Mat& canvas);
  /// Blends `o` into `gray` (CV_32F); returns the box of the pixels it covered.
  cv::Rect2f draw(const TargetObject& o, std::uint64_t seed, cv::Mat& gray);

  TargetSceneSettings s_;
  cv::Mat texture_;  // CV_32F, a margin larger than the frame
  cv::Mat noise_;    // CV_32F unit normal, the texture's size
  cv::Mat canvas_, shape_, warped_, gray_;
};

}  // namespace kestrel::vision
