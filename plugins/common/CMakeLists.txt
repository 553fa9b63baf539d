# kestrel_vision: what several vision plugin folders share (payload types, the grid layout,
# centroid-contour distance, the PCA + GLVQ model, the synthetic floor, overlays, atomic file
# writes, library stderr routed to the log). Plugins link it; it is installed with its
# headers so out-of-tree plugins can use the same types.
add_library(kestrel_vision SHARED
  src/atomic_file.cpp
  src/ccd.cpp
  src/crack_scene.cpp
  src/crack_segment.cpp
  src/device.cpp
  src/floor_scene.cpp
  src/glvq_model.cpp
  src/moments.cpp
  src/grid.cpp
  src/target_scene.cpp
  src/library_noise.cpp
  src/overlay.cpp)
add_library(Kestrel::vision ALIAS kestrel_vision)
set_target_properties(kestrel_vision PROPERTIES EXPORT_NAME vision VERSION ${PROJECT_VERSION}
  SOVERSION ${PROJECT_VERSION_MAJOR})
target_include_directories(kestrel_vision PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(kestrel_vision PUBLIC kestrel_core opencv_core opencv_imgproc Eigen3::Eigen)
kestrel_precompile(kestrel_vision <kestrel/plugin.hpp> <opencv2/imgproc.hpp>)
install(TARGETS kestrel_vision EXPORT KestrelTargets LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(DIRECTORY include/kestrel DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})

# kestrel_link: the links to other systems (UDP and serial endpoints, the MAVLink v2 codec).
# No OpenCV.
add_library(kestrel_link SHARED src/endpoint.cpp src/mavlink.cpp)
add_library(Kestrel::link ALIAS kestrel_link)
set_target_properties(kestrel_link PROPERTIES EXPORT_NAME link VERSION ${PROJECT_VERSION}
  SOVERSION ${PROJECT_VERSION_MAJOR})
target_include_directories(kestrel_link PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(kestrel_link PUBLIC kestrel_core)  # kestrel::Error
install(TARGETS kestrel_link EXPORT KestrelTargets LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})

# Plugins that link kestrel_vision find it two folders up once installed (lib/kestrel/plugins).
function(kestrel_vision_plugin name)
  kestrel_add_plugin(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE kestrel_vision)
  set_target_properties(${name} PROPERTIES INSTALL_RPATH "$ORIGIN/../..")
  kestrel_precompile(${name} <kestrel/plugin.hpp> <opencv2/imgproc.hpp>)
endfunction()
