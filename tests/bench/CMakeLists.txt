# Benchmarks: built with the tests, run by tests/bench/*.sh (never as ctest: timings are
# not tests).
add_executable(chain_bench chain_bench.cpp)
target_link_libraries(chain_bench PRIVATE kestrel_core)
add_dependencies(chain_bench kestrel_testnodes)

find_package(benchmark REQUIRED)
add_executable(micro_bench micro_bench.cpp)
target_link_libraries(micro_bench PRIVATE kestrel_core benchmark::benchmark benchmark::benchmark_main)
