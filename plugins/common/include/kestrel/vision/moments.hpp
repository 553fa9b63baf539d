// Affine moment invariants (Flusser & Suk 1993): what stays the same when a shape is rotated,
// scaled, sheared or seen tilted, so a circle seen as an ellipse measures as a circle
// (thesis §2.4's region proposal by AMIs).
#pragma once

#include <opencv2/core.hpp>

namespace kestrel::vision {

/// I1, I2, I3 of Flusser & Suk from the central moments mu_pq of `m`:
///   I1 = (mu20 mu02 - mu11^2) / mu00^4
///   I2 = (mu30^2 mu03^2 - 6 mu30 mu21 mu12 mu03 + 4 mu30 mu12^3 + 4 mu21^3 mu03
///         - 3 mu21^2 mu12^2) / mu00^10
///   I3 = (mu20 (mu21 mu03 - mu12^2) - mu11 (mu30 mu03 - mu21 mu12)
///         + mu02 (mu30 mu12 - mu21^2)) / mu00^7
/// A filled ellipse has I1 = 1 / (16 pi^2), I2 = I3 = 0; a parallelogram I1 = 1/144. Zeros for
/// an empty shape (m00 = 0).
cv::Vec3d affine_invariants(const cv::Moments& m);

/// The invariants scaled to be compared by Euclidean distance: I1, I3 and I2 divided by the
/// ellipse's I1 to the powers of their order in the moments (1, 2, 3), so an ellipse is
/// (1, 0, 0) and a parallelogram (1.097, 0, 0).
cv::Vec3d scaled_invariants(const cv::Vec3d& i);

}  // namespace kestrel::vision
