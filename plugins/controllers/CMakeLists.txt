# Controllers: detections in, commands out.
kestrel_add_plugin(kestrel_controllers SOURCES velocity_p.cpp)
