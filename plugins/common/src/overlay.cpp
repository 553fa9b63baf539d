#include "kestrel/vision/overlay.hpp"

#include <opencv2/imgproc.hpp>

namespace kestrel::vision {

cv::Mat draw_overlay(const Image& image, const Overlay& o) {
  cv::Mat out;
  if (image.mat.channels() == 1) {
    cv::cvtColor(image.mat, out, cv::COLOR_GRAY2BGR);
  } else if (image.encoding == "rgb8") {
    cv::cvtColor(image.mat, out, cv::COLOR_RGB2BGR);
  } else {
    out = image.mat.clone();
  }
  const cv::Scalar gray(160, 160, 160), green(0, 200, 0), red(0, 0, 255), blue(255, 80, 0);
  if (o.rois) {
    for (const auto& r : o.rois->boxes) cv::rectangle(out, r, gray, 1);
  }
  if (o.classes) {
    for (const auto& w : o.classes->items) {
      if (w.name != o.target_class) cv::rectangle(out, w.roi, gray, 1);
    }
    for (const auto& w : o.classes->items) {
      if (w.name == o.target_class) cv::rectangle(out, w.roi, green, 1);
    }
  }
  auto cross = [&](cv::Point2f c, const cv::Scalar& color) {
    cv::drawMarker(out, cv::Point(int(c.x), int(c.y)), color, cv::MARKER_CROSS, 9, 1);
  };
  if (o.truth && !o.truth->items.empty()) {
    const auto& b = o.truth->items.front().box;
    cross({b.x + b.width / 2, b.y + b.height / 2}, blue);
  }
  if (o.detections && !o.detections->items.empty()) {
    const auto& b = o.detections->items.front().box;
    cv::rectangle(out, cv::Rect(b), red, 1);
    cross({b.x + b.width / 2, b.y + b.height / 2}, red);
  }
  if (o.velocity) {
    cv::Point2f c(out.cols / 2.0f, out.rows / 2.0f);
    // Body frame: forward is up in the image, right is right.
    cv::Point2f tip(c.x + float(o.velocity->vy * o.pixels_per_mps),
                    c.y - float(o.velocity->vx * o.pixels_per_mps));
    cv::arrowedLine(out, c, tip, cv::Scalar(0, 220, 255), 1, cv::LINE_AA, 0, 0.2);
  }
  return out;
}

void declare_overlay_inputs(Spec& s) {
  s.input<Rois>("rois").optional().latest().doc("overlay: windows");
  s.input<Classes>("classes").optional().latest().doc("overlay: verdicts per window");
  s.input<Detections>("detections").optional().latest().doc("overlay: the target (first)");
  s.input<Detections>("truth").optional().latest().doc("overlay: the true position");
  s.input<VelocitySetpoint>("velocity").optional().latest().doc("overlay: the command");
}

OverlayInputs read_overlay_inputs(const Context& ctx) {
  OverlayInputs in;
  in.rois = ctx.input<Rois>("rois");
  in.classes = ctx.input<Classes>("classes");
  in.detections = ctx.input<Detections>("detections");
  in.truth = ctx.input<Detections>("truth");
  in.velocity = ctx.input<VelocitySetpoint>("velocity");
  in.overlay.rois = in.rois.get();
  in.overlay.classes = in.classes.get();
  in.overlay.detections = in.detections.get();
  in.overlay.truth = in.truth.get();
  in.overlay.velocity = in.velocity.get();
  return in;
}

}  // namespace kestrel::vision
