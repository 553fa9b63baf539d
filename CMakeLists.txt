cmake_minimum_required(VERSION 3.25)
project(Kestrel VERSION 0.1.0 DESCRIPTION "Dataflow framework for real-time vision on small vehicles"
        LANGUAGES C CXX)

option(KESTREL_BUILD_TESTS "Build the tests, test plugins and benchmarks" ON)
# A translation unit spends ~40% of a Debug compile parsing json, OpenCV, Eigen and spdlog:
# precompiled once per target, the test nodes' clean Debug build took a third less CPU. On in
# the Makefile's trees; off by default, where ccache (which would need its pch sloppiness)
# does the same job for rebuilds.
option(KESTREL_PCH "Precompile the common heavy headers of each target" OFF)
set(KESTREL_SANITIZE "" CACHE STRING "Sanitizers: empty, 'address' (ASan+UBSan) or 'thread' (TSan)")
set_property(CACHE KESTREL_SANITIZE PROPERTY STRINGS "" address thread)

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
add_compile_options(-Wall -Wextra -Wpedantic)

if(KESTREL_SANITIZE STREQUAL "address")
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
elseif(KESTREL_SANITIZE STREQUAL "thread")
  add_compile_options(-fsanitize=thread -fno-omit-frame-pointer)
  add_link_options(-fsanitize=thread)
elseif(NOT KESTREL_SANITIZE STREQUAL "")
  message(FATAL_ERROR "KESTREL_SANITIZE must be empty, 'address' or 'thread', not '${KESTREL_SANITIZE}'")
endif()

include(GNUInstallDirs)
# The build tree mirrors the install layout, so the runner finds plugins the same way in both.
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/${CMAKE_INSTALL_BINDIR})
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/${CMAKE_INSTALL_LIBDIR})
set(KESTREL_PLUGIN_SUBDIR ${CMAKE_INSTALL_LIBDIR}/kestrel/plugins)
set(KESTREL_PLUGIN_OUTPUT_DIR ${PROJECT_BINARY_DIR}/${KESTREL_PLUGIN_SUBDIR})

find_package(Threads REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs videoio calib3d dnn saliency)
find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(spdlog REQUIRED)
find_package(Boost 1.74 REQUIRED COMPONENTS filesystem)
find_package(PkgConfig REQUIRED)
pkg_check_modules(HTTPLIB REQUIRED IMPORTED_TARGET cpp-httplib)

# Precompiles `ARGN` (headers, <...> or "...") for `target` when KESTREL_PCH is on.
function(kestrel_precompile target)
  if(KESTREL_PCH)
    target_precompile_headers(${target} PRIVATE ${ARGN})
  endif()
endfunction()

add_subdirectory(core)
include(core/cmake/KestrelPlugin.cmake)
add_subdirectory(plugins)

if(KESTREL_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
