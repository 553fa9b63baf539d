# Preprocessors: image in, image, regions, patches or features out.
kestrel_vision_plugin(kestrel_preprocessors
  SOURCES ccd.cpp crop.cpp flatten.cpp grayscale.cpp gray_slice.cpp grid_check.cpp pca.cpp
  LINK opencv_imgproc)
