# An out-of-tree Kestrel plugin: two nodes in one shared object, built against an installed
# Kestrel SDK (cmake -DCMAKE_PREFIX_PATH=/where/kestrel/is ..), and their test.
cmake_minimum_required(VERSION 3.25)
project(first_plugin VERSION 1.0.0 LANGUAGES CXX)

# Without -DCMAKE_BUILD_TYPE, CMake builds unoptimised: a plugin is built for speed unless told.
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Debug, Release, RelWithDebInfo or MinSizeRel" FORCE)
endif()

find_package(Kestrel 0.1 REQUIRED)

# Builds first_plugin.so with hidden visibility and the plugin's exported entry; `cmake
# --install` puts it in Kestrel's plugin folder, where the runner finds it. A node that calls
# more of OpenCV than core names the modules: OPENCV imgproc (cv::Canny), features2d, ...
kestrel_add_plugin(first_plugin SOURCES invert.cpp blend.cpp)

# The test finds the plugin by an absolute path: ctest runs it in the build folder.
enable_testing()
find_package(GTest REQUIRED)
add_executable(first_plugin_test invert_test.cpp)
target_link_libraries(first_plugin_test PRIVATE Kestrel::core GTest::gtest GTest::gtest_main)
target_compile_definitions(first_plugin_test PRIVATE PLUGIN_DIR="$<TARGET_FILE_DIR:first_plugin>")
add_dependencies(first_plugin_test first_plugin)
include(GoogleTest)
gtest_discover_tests(first_plugin_test)
