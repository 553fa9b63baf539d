# Sources: nodes that make frames.
kestrel_add_plugin(kestrel_sources SOURCES test_pattern.cpp LINK opencv_imgproc)
