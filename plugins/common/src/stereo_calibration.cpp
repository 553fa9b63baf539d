#include "kestrel/vision/stereo_calibration.hpp"

#include <cmath>
#include <fstream>
#include <iterator>
#include <kestrel/error.hpp>
#include <opencv2/calib3d.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <system_error>
#include <utility>

#include "kestrel/vision/atomic_file.hpp"

namespace kestrel::vision {
namespace {

namespace fs = std::filesystem;

// A calibration file is a few KB; anything far larger is not one, and is refused before
// OpenCV's parser reads it all into memory.
constexpr std::uintmax_t kMaxFileBytes = 1 << 20;
constexpr int kMaxImageSide = 16384;
// No matrix of the file has more rows or columns than this (D is at most 1x14): a claimed
// size beyond it is refused before OpenCV allocates it.
constexpr int kMaxDim = 16;

std::string shape(const cv::Mat& m) {
  return std::to_string(m.rows) + "x" + std::to_string(m.cols);
}

[[noreturn]] void bad_key(const std::string& where, const std::string& key,
                          const std::string& why) {
  throw Error(ErrorCode::kParam, where + ": key '" + key + "' " + why);
}

// The semantic checks shared by load, save and rectify; `where` names the file (or says
// "calibration" for one made in memory). Shapes first, so that the values can be read.
void check(const StereoCalibration& c, const std::string& where) {
  auto need = [&](const cv::Mat& m, const char* key, int rows, int cols) {
    if (m.empty()) bad_key(where, key, "is missing (empty)");
    if (m.rows != rows || m.cols != cols || m.channels() != 1) {
      bad_key(where, key,
              "is " + shape(m) + ", expected " + std::to_string(rows) + "x" + std::to_string(cols));
    }
    if (m.depth() != CV_64F) bad_key(where, key, "is not a matrix of doubles");
    if (!cv::checkRange(m)) bad_key(where, key, "holds a value that is not finite");
  };
  for (auto [m, key] : {std::pair{&c.K1, "K1"}, std::pair{&c.K2, "K2"}}) {
    need(*m, key, 3, 3);
    const cv::Matx33d k(*m);
    if (k(0, 0) <= 0 || k(1, 1) <= 0) {
      bad_key(where, key,
              "has focal lengths " + std::to_string(k(0, 0)) + ", " + std::to_string(k(1, 1)) +
                  ": both must be positive");
    }
    if (std::abs(k(2, 0)) > 1e-9 || std::abs(k(2, 1)) > 1e-9 || std::abs(k(2, 2) - 1) > 1e-9) {
      bad_key(where, key, "is not a camera matrix: its last row must be [0, 0, 1]");
    }
  }
  for (auto [m, key] : {std::pair{&c.D1, "D1"}, std::pair{&c.D2, "D2"}}) {
    const int n = m->cols;
    if (m->rows != 1 || (n != 4 && n != 5 && n != 8 && n != 12 && n != 14)) {
      bad_key(where, key,
              m->empty() ? "is missing (empty)"
                         : "is " + shape(*m) + ", expected 1x4, 1x5, 1x8, 1x12 or 1x14");
    }
    need(*m, key, 1, n);
  }
  need(c.R, "R", 3, 3);
  const cv::Matx33d r(c.R);
  if (cv::norm(r.t() * r - cv::Matx33d::eye(), cv::NORM_INF) > 1e-3 || cv::determinant(r) <= 0) {
    bad_key(where, "R", "is not a rotation (R^T R = I, det R = 1 within 1e-3)");
  }
  need(c.T, "T", 3, 1);
  if (cv::norm(c.T) <= 0) bad_key(where, "T", "is zero: the two cameras are in one place");
  // The rectification maps are four floats a pixel of this size: a side past kMaxImageSide
  // is a broken file, not a camera, and would ask for gigabytes.
  for (auto [key, side] : {std::pair{"image_width", c.image_size.width},
                           std::pair{"image_height", c.image_size.height}}) {
    if (side <= 0) bad_key(where, key, "is " + std::to_string(side) + ", expected > 0");
    if (side > kMaxImageSide) {
      bad_key(where, key,
              "is " + std::to_string(side) + ", expected at most " + std::to_string(kMaxImageSide));
    }
  }
  if (c.rms && !(std::isfinite(*c.rms) && *c.rms >= 0)) {
    bad_key(where, "rms", "is " + std::to_string(*c.rms) + ", expected a number >= 0");
  }
}

// A matrix key: present, an !!opencv-matrix of at most kMaxDim x kMaxDim, one channel,
// as written. Shapes and values are checked by check().
cv::Mat read_matrix(const cv::FileStorage& fs, const std::string& where, const char* key) {
  cv::FileNode n = fs[key];
  if (n.empty()) bad_key(where, key, "is missing");
  if (!n.isMap() || !n["rows"].isInt() || !n["cols"].isInt() || !n["dt"].isString() ||
      !n["data"].isSeq()) {
    bad_key(where, key, "is not a matrix (expected !!opencv-matrix with rows, cols, dt, data)");
  }
  const int rows = int(n["rows"]), cols = int(n["cols"]);
  if (rows < 1 || cols < 1 || rows > kMaxDim || cols > kMaxDim) {
    bad_key(where, key,
            "is " + std::to_string(rows) + "x" + std::to_string(cols) +
                ", not a size any key of a calibration has");
  }
  cv::Mat m;
  try {
    n >> m;
  } catch (const cv::Exception& e) {
    bad_key(where, key, "is not a valid matrix: " + e.err);
  }
  if (m.empty()) bad_key(where, key, "is an empty matrix");
  if (m.channels() != 1) {
    bad_key(where, key, "has " + std::to_string(m.channels()) + " channels, expected 1");
  }
  return m;
}

// The same numbers in the layout check() wants: doubles, distortion as a row, T as a column
// (OpenCV writes either).
StereoCalibration normalised(StereoCalibration c) {
  for (cv::Mat* m : {&c.K1, &c.D1, &c.K2, &c.D2, &c.R, &c.T}) {
    if (!m->empty() && m->channels() == 1 && m->depth() != CV_64F) m->convertTo(*m, CV_64F);
  }
  if (c.D1.cols == 1) c.D1 = c.D1.t();
  if (c.D2.cols == 1) c.D2 = c.D2.t();
  if (c.T.rows == 1) c.T = c.T.t();
  return c;
}

int read_size(const cv::FileStorage& fs, const std::string& where, const char* key) {
  cv::FileNode n = fs[key];
  if (n.empty()) bad_key(where, key, "is missing");
  if (!n.isInt()) bad_key(where, key, "is not an integer");
  return int(n);
}

}  // namespace

double StereoCalibration::baseline_m() const { return T.empty() ? 0.0 : cv::norm(T); }

StereoCalibration load_stereo_calibration(const fs::path& file) {
  const std::string where = "calibration '" + file.string() + "'";
  std::error_code ec;
  fs::file_status st = fs::status(file, ec);
  if (ec && ec != std::errc::no_such_file_or_directory) {
    throw Error(ErrorCode::kIo, where + " cannot be read: " + ec.message());  // EACCES, ELOOP
  }
  if (!fs::exists(st)) throw Error(ErrorCode::kIo, where + " does not exist");
  if (!fs::is_regular_file(st)) throw Error(ErrorCode::kIo, where + " is not a file");
  std::uintmax_t bytes = fs::file_size(file, ec);
  if (ec) throw Error(ErrorCode::kIo, where + " cannot be read: " + ec.message());
  if (bytes > kMaxFileBytes) {
    throw Error(ErrorCode::kIo, where + " is " + std::to_string(bytes) +
                                    " bytes: not a calibration file (those are a few KB)");
  }
  std::string text;
  {
    std::ifstream in(file, std::ios::binary);
    if (!in.is_open()) throw Error(ErrorCode::kIo, where + " cannot be opened for reading");
    text.assign(std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>());
    if (!in && !in.eof()) throw Error(ErrorCode::kIo, where + " cannot be read");
  }
  const std::string not_fs = where + " is not an OpenCV FileStorage file (YAML, XML or JSON)";
  // OpenCV 4.6's XML parser reads past the end of a text cut short after an attribute's '='
  // (a crash, found by fuzzing cut and mutated files here); its writer ends every file with
  // the root's closing tag, so a file without it is refused before the parser sees it. The
  // YAML and JSON parsers survived the same fuzzing.
  const std::size_t first = text.find_first_not_of(" \t\r\n");
  if (first != std::string::npos && text[first] == '<') {
    const std::size_t last = text.find_last_not_of(" \t\r\n");
    const std::string end = "</opencv_storage>";
    if (last + 1 < end.size() || text.compare(last + 1 - end.size(), end.size(), end) != 0) {
      throw Error(ErrorCode::kIo,
                  not_fs + ": an XML file that does not end with " + end + " (cut short?)");
    }
  }
  cv::FileStorage fs;
  try {
    if (!fs.open(text, cv::FileStorage::READ | cv::FileStorage::MEMORY)) {
      throw Error(ErrorCode::kIo, not_fs);
    }
  } catch (const cv::Exception& e) {
    throw Error(ErrorCode::kIo, not_fs + ": " + e.err);
  }
  // A file that parses but holds no map at the top (a bare list, one scalar) has no keys.
  if (!fs.root().isMap()) throw Error(ErrorCode::kIo, not_fs + ": no keys at its top level");
  StereoCalibration c;
  try {
    c.image_size.width = read_size(fs, where, "image_width");
    c.image_size.height = read_size(fs, where, "image_height");
    c.K1 = read_matrix(fs, where, "K1");
    c.D1 = read_matrix(fs, where, "D1");
    c.K2 = read_matrix(fs, where, "K2");
    c.D2 = read_matrix(fs, where, "D2");
    c.R = read_matrix(fs, where, "R");
    c.T = read_matrix(fs, where, "T");
    if (cv::FileNode n = fs["rms"]; !n.empty()) {
      if (!n.isReal() && !n.isInt()) bad_key(where, "rms", "is not a number");
      c.rms = double(n);
    }
  } catch (const cv::Exception& e) {  // what a malformed node makes OpenCV throw elsewhere
    throw Error(ErrorCode::kParam, where + ": " + e.err);
  }
  c = normalised(std::move(c));
  check(c, where);
  return c;
}

void save_stereo_calibration(const fs::path& file, const StereoCalibration& given) {
  const StereoCalibration calib = normalised(given);
  check(calib, "calibration for '" + file.string() + "'");
  const std::string ext = file.extension().string();
  const int format = ext == ".xml"    ? cv::FileStorage::FORMAT_XML
                     : ext == ".json" ? cv::FileStorage::FORMAT_JSON
                                      : cv::FileStorage::FORMAT_YAML;
  std::string text;
  try {
    cv::FileStorage fs("calibration", cv::FileStorage::WRITE | cv::FileStorage::MEMORY | format);
    if (format != cv::FileStorage::FORMAT_JSON) {  // JSON has no comments
      fs.writeComment("Kestrel stereo calibration: x_right = R x_left + T, T in metres");
    }
    fs << "image_width" << calib.image_size.width << "image_height" << calib.image_size.height;
    fs << "K1" << calib.K1 << "D1" << calib.D1 << "K2" << calib.K2 << "D2" << calib.D2;
    fs << "R" << calib.R << "T" << calib.T;
    if (calib.rms) fs << "rms" << *calib.rms;
    text = fs.releaseAndGetString();
  } catch (const cv::Exception& e) {
    throw Error(ErrorCode::kIo, "cannot write calibration '" + file.string() + "': " + e.err);
  }
  write_file_atomic(file, text);
}

Rectification rectify(const StereoCalibration& given, cv::Size size, double alpha) {
  const StereoCalibration calib = normalised(given);
  check(calib, "calibration");
  if (!(alpha >= -1 && alpha <= 1)) {
    throw Error(ErrorCode::kParam,
                "rectify: alpha " + std::to_string(alpha) + " is outside [-1, 1]");
  }
  // StereoCamera is a horizontal pair with the right camera on the right: a disparity is
  // x_left - x_right > 0. stereoRectify would rectify a vertical rig along columns instead.
  const cv::Vec3d t(calib.T);
  if (std::abs(t[1]) > std::abs(t[0]) || std::abs(t[2]) > std::abs(t[0])) {
    throw Error(ErrorCode::kParam, "calibration: T = [" + std::to_string(t[0]) + ", " +
                                       std::to_string(t[1]) + ", " + std::to_string(t[2]) +
                                       "] is not mostly along x: only a horizontal rig is "
                                       "supported");
  }
  if (t[0] > 0) {
    throw Error(ErrorCode::kParam,
                "calibration: T's x is " + std::to_string(t[0]) +
                    " > 0, so the right camera is left of the left one (cameras swapped?)");
  }
  if (size.empty()) size = calib.image_size;
  Rectification r;
  try {
    cv::stereoRectify(calib.K1, calib.D1, calib.K2, calib.D2, calib.image_size, calib.R, calib.T,
                      r.R1, r.R2, r.P1, r.P2, r.Q, cv::CALIB_ZERO_DISPARITY, alpha, size,
                      &r.left_roi, &r.right_roi);
    // Fixed-point maps (CV_16SC2 and a CV_16UC1 table of 1/32 px steps, finer than any
    // calibration is accurate): remap turns float maps into these block by block at every
    // call. Measured here (672x376, one thread's CPU time): 7.4 ms a bgr8 pair against 8.0
    // with float maps, 4.9 against 5.4 mono8; and 6 bytes a pixel instead of 8.
    cv::initUndistortRectifyMap(calib.K1, calib.D1, r.R1, r.P1, size, CV_16SC2, r.left_map1,
                                r.left_map2);
    cv::initUndistortRectifyMap(calib.K2, calib.D2, r.R2, r.P2, size, CV_16SC2, r.right_map1,
                                r.right_map2);
  } catch (const cv::Exception& e) {
    throw Error(ErrorCode::kParam, "calibration cannot be rectified: " + e.err);
  }
  const cv::Matx34d p1(r.P1), p2(r.P2);
  r.camera.focal_px = p1(0, 0);
  r.camera.principal = {p1(0, 2), p1(1, 2)};
  r.camera.baseline_m = std::abs(p2(0, 3) / p2(0, 0));
  r.camera.size = size;
  return r;
}

void Rectification::apply(const cv::Mat& left, const cv::Mat& right, cv::Mat& left_out,
                          cv::Mat& right_out) const {
  cv::remap(left, left_out, left_map1, left_map2, cv::INTER_LINEAR);
  cv::remap(right, right_out, right_map1, right_map2, cv::INTER_LINEAR);
}

}  // namespace kestrel::vision
