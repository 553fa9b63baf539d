// A stereo rig's calibration file (OpenCV FileStorage, the keys of OpenCV's stereo_calib
// sample) and the rectification it gives: what the `stereo` source reads and the
// `stereo_calibrate` sink writes (thesis ch. 3).
//
// The file, YAML here (XML and JSON are read and written the same way, by the extension):
//
//   %YAML:1.0
//   image_width: 672          # the size the rig was calibrated at (each camera's image)
//   image_height: 376
//   K1: !!opencv-matrix       # left camera matrix, 3x3
//     rows: 3
//     cols: 3
//     dt: d
//     data: [350., 0., 335.5, 0., 350., 187.5, 0., 0., 1.]
//   D1: !!opencv-matrix       # left distortion, 1x4, 1x5, 1x8, 1x12 or 1x14 (or Nx1)
//   K2, D2                    # the same for the right camera
//   R: !!opencv-matrix        # rotation from the left camera's frame to the right's, 3x3
//   T: !!opencv-matrix        # translation, metres: x_right = R x_left + T, 3x1 (or 1x3)
//   rms: 0.12                 # optional: stereoCalibrate's reprojection error, pixels
#pragma once

#include <filesystem>
#include <kestrel/vision/stereo.hpp>
#include <opencv2/core.hpp>
#include <optional>

namespace kestrel::vision {

/// Both cameras' intrinsics and the rig's extrinsics, all CV_64F.
struct StereoCalibration {
  cv::Mat K1, D1, K2, D2;     ///< camera matrices 3x3, distortion 1xN (N 4, 5, 8, 12 or 14)
  cv::Mat R, T;               ///< left to right: x_r = R x_l + T; T 3x1 in metres
  cv::Size image_size;        ///< each camera's image size at calibration
  std::optional<double> rms;  ///< reprojection error of the calibration, pixels, if known

  /// |T|: the distance between the optical centres, metres.
  double baseline_m() const;
};

/// Reads a calibration file (YAML, XML or JSON, as cv::FileStorage detects it). Checks every
/// key: present, a matrix of the shape above (or a positive integer size, a number rms),
/// finite values, positive focal lengths, R a rotation, T not zero. Throws kestrel::Error
/// naming the file and, where one is at fault, the key: kIo when the file is missing or not a
/// FileStorage file at all, kParam for a missing or malformed key. Never crashes on a bad file.
StereoCalibration load_stereo_calibration(const std::filesystem::path& file);

/// Writes `calib` to `file` (format by its extension: .xml, .json, else YAML) atomically
/// (write_file_atomic: a part file renamed into place), so that a failed write never leaves
/// a half-written calibration. Throws kestrel::Error (kIo) naming the file; kParam when
/// `calib` itself is malformed (the checks of load_stereo_calibration).
void save_stereo_calibration(const std::filesystem::path& file, const StereoCalibration& calib);

/// The maps that rectify a pair, and the geometry of the rectified pair.
struct Rectification {
  cv::Mat left_map1, left_map2;  ///< cv::remap maps, CV_16SC2 + CV_16UC1 (fixed point)
  cv::Mat right_map1, right_map2;
  cv::Mat R1, R2, P1, P2, Q;     ///< what cv::stereoRectify gives
  cv::Rect left_roi, right_roi;  ///< the pixels valid in both rectified images
  StereoCamera camera;           ///< focal P1(0,0), principal P1, baseline |P2(0,3)/P2(0,0)|

  /// Rectifies a pair into `left_out`, `right_out` (bilinear; reuses their buffers).
  void apply(const cv::Mat& left, const cv::Mat& right, cv::Mat& left_out,
             cv::Mat& right_out) const;
};

/// Rectification by cv::stereoRectify (CALIB_ZERO_DISPARITY: the principal points agree, so
/// a point at infinity has disparity 0) and cv::initUndistortRectifyMap for both cameras.
/// `size`: the rectified images' size, an empty size for the calibration's image size (the
/// images fed to apply() must have calib.image_size). `alpha`: stereoRectify's free scaling,
/// 0 (only valid pixels) to 1 (every source pixel kept), -1 for OpenCV's default. Throws
/// kestrel::Error (kParam) for a malformed `calib` or alpha outside [-1, 1].
///
/// @code
/// auto calib = kestrel::vision::load_stereo_calibration("rig.yml");
/// auto rect = kestrel::vision::rectify(calib, cv::Size(), 0);
/// rect.apply(left, right, left_rect, right_rect);  // rows now correspond
/// double z = rect.camera.depth(disparity_px);
/// @endcode
Rectification rectify(const StereoCalibration& calib, cv::Size size = cv::Size(), double alpha = 0);

}  // namespace kestrel::vision
