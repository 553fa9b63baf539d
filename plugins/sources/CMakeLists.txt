# Sources: nodes that make frames (synthetic cameras, data sets, video, a stereo rig), read
# a flight controller and take DDS topics.
kestrel_vision_plugin(kestrel_sources
  SOURCES attitude.cpp dds_subscribe.cpp image_folder.cpp mavlink_in.cpp stereo.cpp synthetic_chessboard.cpp
          synthetic_crack.cpp synthetic_floor.cpp synthetic_stereo.cpp synthetic_targets.cpp
          test_pattern.cpp video.cpp
  LINK opencv_imgproc opencv_imgcodecs opencv_videoio opencv_calib3d kestrel_link kestrel_dds)
