# Sources: nodes that make frames (synthetic cameras, data sets, video, a stereo rig) and read
# a flight controller.
kestrel_vision_plugin(kestrel_sources
  SOURCES attitude.cpp image_folder.cpp mavlink_in.cpp stereo.cpp synthetic_chessboard.cpp
          synthetic_crack.cpp synthetic_floor.cpp synthetic_stereo.cpp synthetic_targets.cpp
          test_pattern.cpp video.cpp
  LINK opencv_imgproc opencv_imgcodecs opencv_videoio opencv_calib3d kestrel_link)
