add_library(kestrel_core SHARED
  src/buffer_pool.cpp
  src/context.cpp
  src/cpu_pin.cpp
  src/cv_parallel.cpp
  src/cycle_clock.cpp
  src/error.cpp
  src/graph.cpp
  src/log.cpp
  src/memory.cpp
  src/metrics_server.cpp
  src/monitor.cpp
  src/node.cpp
  src/params.cpp
  src/pipeline.cpp
  src/pipelined.cpp
  src/pool.cpp
  src/registry.cpp
  src/report.cpp
  src/report_html.cpp
  src/runtime.cpp
  src/schema.cpp
  src/skeleton.cpp
  src/sequential.cpp
  src/source_map.cpp
  src/spec.cpp
  src/stats.cpp
  src/testing.cpp)
add_library(Kestrel::core ALIAS kestrel_core)
set_target_properties(kestrel_core PROPERTIES
  OUTPUT_NAME kestrel
  EXPORT_NAME core
  VERSION ${PROJECT_VERSION}
  SOVERSION ${PROJECT_VERSION_MAJOR}
  CXX_VISIBILITY_PRESET hidden
  VISIBILITY_INLINES_HIDDEN ON)
target_include_directories(kestrel_core PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(kestrel_core PUBLIC cxx_std_20)
target_compile_definitions(kestrel_core
  PUBLIC BOOST_DLL_USE_STD_FS
  PRIVATE KESTREL_INSTALL_PLUGIN_DIR="${CMAKE_INSTALL_PREFIX}/${KESTREL_PLUGIN_SUBDIR}")
if(KESTREL_SANITIZE)
  # The sanitizer runtime owns operator new; memory attribution is then reported as off.
  target_compile_definitions(kestrel_core PRIVATE KESTREL_NO_ALLOC_HOOKS)
endif()
target_link_libraries(kestrel_core
  PUBLIC opencv_core Eigen3::Eigen nlohmann_json::nlohmann_json Boost::headers Threads::Threads
  PRIVATE spdlog::spdlog PkgConfig::HTTPLIB ${CMAKE_DL_LIBS})

kestrel_precompile(kestrel_core <kestrel/plugin.hpp> <spdlog/spdlog.h> <filesystem> <map> <mutex>
  <thread>)

add_executable(kestrel cli/main.cpp)
target_link_libraries(kestrel PRIVATE kestrel_core spdlog::spdlog)
# The runner finds libkestrel in ../lib, in the build tree and in an install alike.
set_target_properties(kestrel PROPERTIES INSTALL_RPATH "$ORIGIN/../${CMAKE_INSTALL_LIBDIR}")

include(CMakePackageConfigHelpers)
install(TARGETS kestrel_core EXPORT KestrelTargets
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(TARGETS kestrel RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(DIRECTORY include/kestrel DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
install(EXPORT KestrelTargets NAMESPACE Kestrel:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/Kestrel)
configure_package_config_file(cmake/KestrelConfig.cmake.in
  ${PROJECT_BINARY_DIR}/KestrelConfig.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/Kestrel)
write_basic_package_version_file(${PROJECT_BINARY_DIR}/KestrelConfigVersion.cmake
  COMPATIBILITY SameMajorVersion)
install(FILES
  ${PROJECT_BINARY_DIR}/KestrelConfig.cmake
  ${PROJECT_BINARY_DIR}/KestrelConfigVersion.cmake
  cmake/KestrelPlugin.cmake cmake/plugin_entry.cpp.in
  DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/Kestrel)
