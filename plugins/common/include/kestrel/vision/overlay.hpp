// Drawing a frame's analysis over it, for the image and video writers.
#pragma once

#include <kestrel/context.hpp>
#include <kestrel/spec.hpp>
#include <kestrel/types.hpp>
#include <memory>
#include <opencv2/core.hpp>

#include "kestrel/vision/types.hpp"

namespace kestrel::vision {

/// What to draw; null members are left out.
struct Overlay {
  const Rois* rois = nullptr;              ///< thin gray boxes
  const Classes* classes = nullptr;        ///< windows: green for `target_class`, gray otherwise
  const Detections* detections = nullptr;  ///< the first item (the target): red box and cross
  const Detections* truth = nullptr;       ///< ground truth: blue cross
  const VelocitySetpoint* velocity = nullptr;  ///< arrow from the centre, up = forward
  std::string target_class = "cap";
  double pixels_per_mps = 60;  ///< arrow length per m/s
};

/// A bgr8 copy of `image` (mono8 or bgr8) with `overlay` drawn on it.
cv::Mat draw_overlay(const Image& image, const Overlay& overlay);

/// Declares a writer's optional overlay inputs, all `sync: latest` so that none holds a frame
/// back: rois, classes, detections, truth, velocity.
void declare_overlay_inputs(Spec& spec);

/// The overlay inputs of this call; keeps the payloads alive while the Overlay is used.
struct OverlayInputs {
  std::shared_ptr<const Rois> rois;
  std::shared_ptr<const Classes> classes;
  std::shared_ptr<const Detections> detections, truth;
  std::shared_ptr<const VelocitySetpoint> velocity;
  Overlay overlay;
};
OverlayInputs read_overlay_inputs(const Context& ctx);

}  // namespace kestrel::vision
