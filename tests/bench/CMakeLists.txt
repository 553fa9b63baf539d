# Benchmarks: built with the tests, run by tests/bench/*.sh (never as ctest: timings are
# not tests). cores.sh runs the kestrel runner alone.
add_executable(chain_bench chain_bench.cpp)
target_link_libraries(chain_bench PRIVATE kestrel_core)
add_dependencies(chain_bench kestrel_testnodes)

find_package(benchmark REQUIRED)
add_executable(micro_bench micro_bench.cpp)
target_link_libraries(micro_bench PRIVATE kestrel_core benchmark::benchmark benchmark::benchmark_main)

# The cap detector against a hand-written loop over the same functions (issue #11: within 3%),
# and under the pool against a hand-written two-thread loop.
set(KESTREL_BENCH_PLUGIN_DIR ${CMAKE_CURRENT_BINARY_DIR}/plugins)
kestrel_add_plugin(kestrel_bench_nodes NO_INSTALL SOURCES bench_replay.cpp
  OUTPUT_DIRECTORY ${KESTREL_BENCH_PLUGIN_DIR})
target_link_libraries(kestrel_bench_nodes PRIVATE kestrel_vision)
add_executable(cap_vs_loop cap_vs_loop.cpp)
target_link_libraries(cap_vs_loop PRIVATE kestrel_core kestrel_vision opencv_imgproc)
target_compile_definitions(cap_vs_loop PRIVATE KESTREL_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  KESTREL_BENCH_PLUGIN_DIR="${KESTREL_BENCH_PLUGIN_DIR}")
add_dependencies(cap_vs_loop kestrel_bench_nodes kestrel_sources kestrel_preprocessors kestrel_classifiers)

# The MAVLink codec and its UDP link: messages per second (issue #14).
add_executable(mavlink_bench mavlink_bench.cpp)
target_link_libraries(mavlink_bench PRIVATE kestrel_link benchmark::benchmark
  benchmark::benchmark_main)

# Cyclone DDS alone with Kestrel's sensor_msgs/msg/Image and QoS, for tests/bench/dds.sh: the
# generated types compiled in, not linked from kestrel_dds, so that libkestrel (its allocator
# hooks and heap thresholds) is not in the process.
set(_dds_gen ${PROJECT_BINARY_DIR}/plugins/common/dds_gen)
add_executable(dds_bare dds_bare.cpp ${_dds_gen}/ros2_msgs.c)
target_include_directories(dds_bare PRIVATE ${_dds_gen})
find_package(CycloneDDS REQUIRED)  # imported targets are seen only in the directory that finds them
target_link_libraries(dds_bare PRIVATE CycloneDDS::ddsc)
add_dependencies(dds_bare kestrel_dds)  # which generates ros2_msgs.{c,h}
