# A shared library of plugins/common, installed beside libkestrel with the headers under
# include/kestrel: kestrel_common_library(NAME EXPORT_NAME sources... LINK libs...).
function(kestrel_common_library name export_name)
  cmake_parse_arguments(ARG "" "" "LINK" ${ARGN})
  add_library(${name} SHARED ${ARG_UNPARSED_ARGUMENTS})
  add_library(Kestrel::${export_name} ALIAS ${name})
  set_target_properties(${name} PROPERTIES EXPORT_NAME ${export_name} VERSION ${PROJECT_VERSION}
    SOVERSION ${PROJECT_VERSION_MAJOR})
  target_include_directories(${name} PUBLIC
    $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
    $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
  target_link_libraries(${name} PUBLIC ${ARG_LINK})
  install(TARGETS ${name} EXPORT KestrelTargets LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
endfunction()
install(DIRECTORY include/kestrel DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})

# kestrel_vision: what several vision plugin folders share (payload types, the grid layout,
# centroid-contour distance, the PCA + GLVQ model, the synthetic floor, overlays, atomic file
# writes, library stderr routed to the log, stereo calibration files and rectification, the
# synthetic stereo hall).
# Plugins link it; out-of-tree plugins can use the same types.
kestrel_common_library(kestrel_vision vision
  src/atomic_file.cpp src/ccd.cpp src/conv2d.cpp src/crack_scene.cpp src/crack_segment.cpp src/device.cpp
  src/floor_scene.cpp src/glvq_model.cpp src/moments.cpp src/grid.cpp src/target_scene.cpp
  src/library_noise.cpp src/overlay.cpp src/stereo_calibration.cpp src/stereo_scene.cpp
  LINK kestrel_core opencv_core opencv_imgproc opencv_calib3d Eigen3::Eigen)
kestrel_precompile(kestrel_vision <kestrel/plugin.hpp> <opencv2/imgproc.hpp>)

# kestrel_link: the links to other systems (UDP and serial endpoints, the MAVLink v2 codec).
# No OpenCV; kestrel_core for kestrel::Error.
kestrel_common_library(kestrel_link link src/endpoint.cpp src/mavlink.cpp LINK kestrel_core)

# Plugins that link kestrel_vision find it two folders up once installed (lib/kestrel/plugins).
function(kestrel_vision_plugin name)
  kestrel_add_plugin(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE kestrel_vision)
  set_target_properties(${name} PROPERTIES INSTALL_RPATH "$ORIGIN/../..")
  kestrel_precompile(${name} <kestrel/plugin.hpp> <opencv2/imgproc.hpp>)
endfunction()

# kestrel_dds: the DDS nodes' shared part over Cyclone DDS's C API: the ROS 2 messages (C types
# generated from idl/ros2_msgs.idl by idlc at build time), the participant of each domain, the
# link QoS and the packet header in std_msgs/Header. The loopback configuration in graphs/dds
# is compiled in as the default.
find_package(CycloneDDS REQUIRED)
find_program(KESTREL_IDLC idlc REQUIRED)  # Debian's cyclonedds-tools
set(_dds_gen ${CMAKE_CURRENT_BINARY_DIR}/dds_gen)
set(_dds_idl ${CMAKE_CURRENT_SOURCE_DIR}/idl/ros2_msgs.idl)
add_custom_command(
  OUTPUT ${_dds_gen}/ros2_msgs.c ${_dds_gen}/ros2_msgs.h
  COMMAND ${CMAKE_COMMAND} -E make_directory ${_dds_gen}
  COMMAND ${KESTREL_IDLC} -Wno-implicit-extensibility -o ${_dds_gen} ${_dds_idl}
  DEPENDS ${_dds_idl}
  COMMENT "idlc: ROS 2 messages for the DDS nodes")
set(_dds_config ${PROJECT_SOURCE_DIR}/graphs/dds/loopback.xml)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${_dds_config})
file(READ ${_dds_config} KESTREL_DDS_LOOPBACK)
file(WRITE ${_dds_gen}/dds_loopback_config.hpp.tmp
  "// Generated from graphs/dds/loopback.xml.\n#pragma once\n"
  "namespace kestrel::dds {\ninline constexpr const char* kLoopbackConfig = R\"xml(${KESTREL_DDS_LOOPBACK})xml\";\n}\n")
configure_file(${_dds_gen}/dds_loopback_config.hpp.tmp ${_dds_gen}/dds_loopback_config.hpp COPYONLY)
kestrel_common_library(kestrel_dds dds src/dds.cpp ${_dds_gen}/ros2_msgs.c
  LINK kestrel_core opencv_core CycloneDDS::ddsc)
target_include_directories(kestrel_dds PUBLIC $<BUILD_INTERFACE:${_dds_gen}>)
set_source_files_properties(${_dds_gen}/ros2_msgs.c PROPERTIES SKIP_PRECOMPILE_HEADERS ON
  SKIP_UNITY_BUILD_INCLUSION ON)
install(FILES ${_dds_gen}/ros2_msgs.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/kestrel/dds)
