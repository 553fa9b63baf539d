// Payload types shared by the vision plugins (sources, preprocessors, classifiers, sinks).
//
// A frame's windows travel together: grid_check's Rois become one Patches packet, then one
// FeatureSet, then one Classes packet, so every node sees all windows of a frame in one call
// and the frame's header (sequence number, capture time) stays one header.
#pragma once

#include <kestrel/types.hpp>
#include <opencv2/core.hpp>
#include <string>
#include <vector>

namespace kestrel::vision {

/// Image patches cut from one frame, one per region, in the order of the regions.
struct Patches {
  std::vector<cv::Mat> images;  ///< views into the frame (no copy) unless a node copied
  std::vector<cv::Rect> rois;   ///< where each patch lies in the frame
  cv::Size frame_size;
  std::string encoding = "mono8";
};

/// Feature vectors of one frame's patches (or of one whole image), in patch order.
struct FeatureSet {
  std::vector<Features> items;  ///< values and the patch's roi in frame pixels
  /// Per item: bounding box of the shape the features describe (ccd: the main blob), in frame
  /// pixels; an empty box where there is none or the extractor has no notion of one.
  std::vector<cv::Rect2f> shapes;
  cv::Size frame_size;
};

/// The class of a sample: `name` is the key (a data set's folder name); `id` is its index
/// among the data set's sorted class names.
struct Label {
  int id = -1;
  std::string name;
};

/// A classifier's verdict on one feature vector.
struct WindowClass {
  int label = -1;      ///< index into the model's class names
  std::string name;    ///< class name
  float distance = 0;  ///< squared Euclidean distance to the winning prototype (d1)
  float mu = 0;        ///< GLVQ relative distance (d1 - d2) / (d1 + d2), in [-1, 0]
  cv::Rect roi;        ///< the window, in frame pixels
  cv::Rect2f shape;    ///< the shape's box, in frame pixels (empty: none)
};

/// Verdicts on every feature vector of one frame, in input order.
struct Classes {
  std::vector<WindowClass> items;
  cv::Size frame_size;
};

}  // namespace kestrel::vision

KESTREL_TYPE(kestrel::vision::Patches, "vision.patches");
KESTREL_TYPE(kestrel::vision::FeatureSet, "vision.features");
KESTREL_TYPE(kestrel::vision::Label, "vision.label");
KESTREL_TYPE(kestrel::vision::Classes, "vision.classes");
