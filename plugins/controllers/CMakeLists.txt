# Controllers: detections in, commands out; objects of a depth map in, commands or a pose out.
kestrel_vision_plugin(kestrel_controllers
  SOURCES collision_area.cpp landmark_odometry.cpp velocity_p.cpp yaw_setpoint.cpp
  LINK opencv_imgproc)
