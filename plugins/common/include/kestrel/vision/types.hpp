// Payload types shared by the vision plugins (sources, preprocessors, classifiers, sinks).
//
// A frame's windows travel together: grid_check's Rois become one Patches packet, then one
// FeatureSet, then one Classes packet, so every node sees all windows of a frame in one call
// and the frame's header (sequence number, capture time) stays one header.
#pragma once

#include <kestrel/types.hpp>
#include <memory>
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
  /// The frame the views are cut from (crop's input payload), or null. It keeps that pooled
  /// frame from going back to its pool before this object's views are dropped: a frame whose
  /// pixels a free Patches object still shared would lose its block there (Recycle), and a
  /// steady stream would allocate a frame every time.
  std::shared_ptr<const void> source;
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
  /// Per class of the model, the classifier's probability (cnn: softmax, sums to 1); empty
  /// for a classifier that gives none (glvq).
  std::vector<float> scores;
};

/// Verdicts on every feature vector of one frame, in input order.
struct Classes {
  std::vector<WindowClass> items;
  cv::Size frame_size;
};

/// One border of a mask's region (or of a hole in it), with its measures.
struct Contour {
  std::vector<cv::Point> points;  ///< every border pixel, in tracing order
  double area = 0;  ///< cv::contourArea: the polygon through the border pixels' centres
  cv::Rect box;     ///< bounding box of the points
  int parent = -1;  ///< a hole's: index of the region's outer border in the same list
  bool hole = false;
  float score = 0;       ///< a scorer's value for it (crack_segmenter's discriminator), else 0
  bool accepted = true;  ///< whether that scorer kept it; true where nothing scored it
};

/// The contours of one frame's mask.
struct Contours {
  std::vector<Contour> items;
  cv::Size frame_size;
};

}  // namespace kestrel::vision

// A pooled Patches may still share pixels with a reader's copy of a patch or with its source
// frame: drop the views (and the frame) before the object is filled again.
template <>
struct kestrel::Recycle<kestrel::vision::Patches> {
  static void prepare(kestrel::vision::Patches& p) {
    for (cv::Mat& m : p.images) kestrel::release_if_shared(m);
    p.source.reset();
  }
};

KESTREL_TYPE(kestrel::vision::Patches, "vision.patches");
KESTREL_TYPE(kestrel::vision::FeatureSet, "vision.features");
KESTREL_TYPE(kestrel::vision::Label, "vision.label");
KESTREL_TYPE(kestrel::vision::Classes, "vision.classes");
KESTREL_TYPE(kestrel::vision::Contours, "vision.contours");
