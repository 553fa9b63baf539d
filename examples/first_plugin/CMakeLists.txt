# An out-of-tree Kestrel plugin: two nodes in one shared object, built against an installed
# Kestrel SDK (cmake -DCMAKE_PREFIX_PATH=/where/kestrel/is ..).
cmake_minimum_required(VERSION 3.25)
project(first_plugin VERSION 1.0.0 LANGUAGES CXX)

find_package(Kestrel 0.1 REQUIRED)

# Builds first_plugin.so with hidden visibility and the plugin's exported entry; `cmake
# --install` puts it in Kestrel's plugin folder, where the runner finds it.
kestrel_add_plugin(first_plugin SOURCES invert.cpp blend.cpp)
