// OpenCV's parallel_for_ run on Kestrel's own workers, so that what a node's OpenCV calls do
// on other threads (StereoSGBM, remap, filters, resize split into stripes) is the node's CPU
// time and memory, not an unattributed share of the process.
#pragma once

namespace kestrel::detail {

/// Makes Kestrel's backend OpenCV's parallel_for_ backend, once a process (later calls do
/// nothing). The caller of a region runs stripes itself; up to cv::getNumThreads() - 1
/// workers, started on the first region and asleep between regions, take the others. A
/// worker runs under the calling thread's node tag (its allocations are the node's) and adds
/// its thread CPU time for the region to the tag's helper_cpu_ns. Called when the first
/// Pipeline is built, before any node is loaded, since OpenCV's setParallelForBackend must not
/// race a region.
void install_cv_parallel();

}  // namespace kestrel::detail
