# Controllers: detections or objects in, commands out.
kestrel_vision_plugin(kestrel_controllers
  SOURCES collision_area.cpp velocity_p.cpp yaw_setpoint.cpp
  LINK opencv_imgproc)
