# Preprocessors: image in, image (or regions) out.
kestrel_add_plugin(kestrel_preprocessors SOURCES grayscale.cpp gray_slice.cpp LINK opencv_imgproc)
