# Classifiers: features in, classes and detections out.
kestrel_vision_plugin(kestrel_classifiers SOURCES glvq.cpp)
