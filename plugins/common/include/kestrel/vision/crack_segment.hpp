// Crack segmentation by morphology and watershed (thesis §2.3, Table 2.5, eqs (2.3)-(2.4) of
// the text, which the issue calls (2.1)-(2.2), and the perpendicular-profile test of Fig
// 2.22): the algorithm behind the crack_segmenter node, kept here so tests and tuning runs
// can call it without the framework.
#pragma once

#include <cstdint>
#include <opencv2/core.hpp>
#include <vector>

#include "kestrel/vision/types.hpp"

namespace kestrel::vision {

/// Step 7: how a candidate is told from a crack-like distractor.
enum class CrackDiscriminator {
  /// Eqs (2.3)-(2.4): score = mean gray of the candidate's contact contour (where its
  /// watershed area meets the background) minus the mean gray of the area itself; a crack
  /// is darker than its rim. Accepted when score >= mean_threshold (gray levels).
  kMean,
  /// Fig 2.22: profiles across the candidate, perpendicular to the straight line through it
  /// (its principal axis), one every `profile_step` px along that line. Where each profile's
  /// dip lies (its pixels' offsets weighted by how much darker than the rim they are) wanders
  /// with a crack and stays on one line for a joint, a scratch or the edge of a stain or a
  /// shadow: the score is the RMS distance of the dips from their least-squares line, in
  /// pixels, a crack when >= profile_threshold. The frame is cut into squares of
  /// `profile_cell` px and a candidate's piece in each square is judged alone (its own axis
  /// and profiles), so that a straight joint a crack crosses is rejected away from the
  /// crossing; a piece too short for 4 profiles takes the whole candidate's score. Only
  /// candidates that pass kMean's test are profiled (the others score 0); a candidate's
  /// score is its best piece's.
  kProfile,
};

/// The parameters of Table 2.5's steps; sizes are kernel widths in pixels (odd).
struct CrackSegmentSettings {
  int erode_size = 3;        ///< step 1: erosion that widens dark lines
  int background_size = 15;  ///< step 2: closing of the eroded image taken as the crack-free
                             ///< surface, Otsu on (surface - eroded); 0: Otsu on the eroded
                             ///< image itself, as the thesis (lighting then decides)
  double otsu_scale = 1.0;   ///< step 2: Otsu's level times this
  int open_size = 3;         ///< step 3: opening (erode and dilate) of the binary image
  double min_area = 30;      ///< step 4: seeds of a smaller contour area are dropped
  int band = 4;              ///< step 5: width of the undecided band around the seeds, px
  CrackDiscriminator discriminator = CrackDiscriminator::kProfile;
  double mean_threshold = 12;      ///< step 7: kMean's threshold (kProfile's first test too),
                                   ///< gray levels
  double profile_threshold = 1.0;  ///< step 7, kProfile: pixels
  int profile_step = 4;            ///< step 7, kProfile: spacing of the profiles, px
  int profile_cell = 96;           ///< step 7, kProfile: side of the squares whose pieces are
                                   ///< judged alone, px (0: whole candidates)
};

/// Each step's image (Fig 2.21), made only when asked: mono8 for 1-3 (views of the work
/// buffers, valid until the next call), bgr8 for 4-7.
struct CrackSteps {
  cv::Mat eroded;     ///< 1: the eroded gray image
  cv::Mat binary;     ///< 2: Otsu's binarisation, crack side white
  cv::Mat opened;     ///< 3: after erode and dilate
  cv::Mat markers;    ///< 4: the seed contours, one colour each, background marker gray
  cv::Mat watershed;  ///< 5: the watershed areas, one colour each, lines white
  cv::Mat binding;    ///< 6: the bound candidates, one colour each, contact contours white
  cv::Mat result;     ///< 7: the frame with accepted candidates green, rejected red
};

/// Work buffers kept from frame to frame by the caller (a node keeps one per context).
struct CrackWork {
  cv::Mat eroded, surface, feature, binary, opened, seeds, grown, markers, colour, smooth;
  std::vector<std::vector<cv::Point>> contours;
  std::vector<int> parent, count, order, start;
  std::vector<double> sums, slices;
  std::vector<float> scores, whole, cell_scores;
  std::vector<int> cell_base, cell_count, cell_fill, cell_pixels;
  std::vector<unsigned char> verdicts;
  double otsu_level = 0;  ///< step 2's level of the last frame
  int seeds_kept = 0;     ///< step 4's markers of the last frame
  int candidates = 0;     ///< step 6's bound candidates of the last frame
  int accepted = 0;       ///< those step 7 judged cracks (in at least one piece)
};

/// Segments the cracks of `gray` (mono8) into `mask` (mono8 0 / 255, its size): the pixels
/// of step 2 inside the accepted candidates (a watershed area reaches to where its flood met
/// the background's, wider than the crack). `colour`,
/// when not empty, is the same frame as bgr8 (the watershed's input; made from gray
/// otherwise). `candidates`, when given, gets every bound candidate's outer contour with its
/// score and verdict; `steps`, when given, every step's image.
void segment_cracks(const cv::Mat& gray, const cv::Mat& colour, const CrackSegmentSettings& s,
                    CrackWork& work, cv::Mat& mask, Contours* candidates = nullptr,
                    CrackSteps* steps = nullptr);

}  // namespace kestrel::vision
