# Preprocessors: image in, image, regions, patches or features out; stereo pairs in, depth out.
kestrel_vision_plugin(kestrel_preprocessors
  SOURCES blur.cpp canny.cpp ccd.cpp contours.cpp crack_segmenter.cpp crop.cpp crop_resize.cpp
          depth.cpp depth_fill.cpp disparity.cpp erect.cpp flatten.cpp grayscale.cpp
          gray_slice.cpp grid_check.cpp hough_circles.cpp mask_overlay.cpp moments_filter.cpp
          morphology.cpp object_depth.cpp pca.cpp saliency.cpp threshold.cpp
  LINK opencv_imgproc opencv_saliency opencv_calib3d)
# pca.cpp sets Eigen's stack limit before it includes Eigen: no precompiled header for it,
# and in a unity build a translation unit of its own.
set_source_files_properties(pca.cpp PROPERTIES SKIP_PRECOMPILE_HEADERS ON
  SKIP_UNITY_BUILD_INCLUSION ON)
