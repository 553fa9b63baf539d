# Controllers: detections in, commands out; objects of a depth map in, a pose out.
kestrel_vision_plugin(kestrel_controllers SOURCES landmark_odometry.cpp velocity_p.cpp)
