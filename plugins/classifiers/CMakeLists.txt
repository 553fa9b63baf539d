# Classifiers: features in, classes and detections out.
kestrel_vision_plugin(kestrel_classifiers SOURCES cnn.cpp glvq.cpp
  LINK opencv_dnn opencv_imgproc)
