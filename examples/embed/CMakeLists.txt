# Embedding the runtime in a program of your own. Builds in Kestrel's tree, or on its own
# against an installed SDK (cmake -DCMAKE_PREFIX_PATH=/where/kestrel/is ..).
cmake_minimum_required(VERSION 3.25)
project(kestrel_embed LANGUAGES CXX)
if(NOT TARGET Kestrel::core)
  find_package(Kestrel 0.1 REQUIRED)
endif()
add_executable(embed main.cpp)
target_link_libraries(embed PRIVATE Kestrel::core)
