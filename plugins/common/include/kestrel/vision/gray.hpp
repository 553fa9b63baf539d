// The 8-bit frames the image preprocessors take (morphology, threshold, blur, canny, contours,
// crack_segmenter): mono8 as it is, bgr8 and rgb8 per channel or through one gray channel.
#pragma once

#include <kestrel/error.hpp>
#include <kestrel/types.hpp>
#include <opencv2/imgproc.hpp>
#include <string>
#include <string_view>

namespace kestrel::vision {

/// Throws Error(kNode) "NODE takes mono8, bgr8 or rgb8, not ENC" unless `in` is one of those,
/// with as many 8-bit channels as its encoding says.
inline void check_8bit(const Image& in, std::string_view node) {
  const int want = in.encoding == "mono8"                           ? CV_8UC1
                   : in.encoding == "bgr8" || in.encoding == "rgb8" ? CV_8UC3
                                                                    : -1;
  if (want < 0 || in.mat.type() != want) {
    std::string what = in.encoding;
    if (want >= 0)
      what += " with " + std::to_string(in.mat.channels()) + " channel(s) of depth " +
              std::to_string(in.mat.depth());
    throw Error(ErrorCode::kNode, std::string(node) + " takes mono8, bgr8 or rgb8, not " + what);
  }
}

/// The one gray channel of `in` (ITU-R BT.601 weights, as the grayscale node): a mono8 frame
/// as it is (no copy), a colour one converted into `scratch` (a buffer the caller keeps, so
/// a stream of one size allocates once). Checks the encoding as check_8bit does.
inline const cv::Mat& gray_of(const Image& in, cv::Mat& scratch, std::string_view node) {
  check_8bit(in, node);
  if (in.encoding == "mono8") return in.mat;
  cv::cvtColor(in.mat, scratch, in.encoding == "bgr8" ? cv::COLOR_BGR2GRAY : cv::COLOR_RGB2GRAY);
  return scratch;
}

}  // namespace kestrel::vision
