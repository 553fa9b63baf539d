# plugins/common is the library the vision plugins share; then one shared object per folder.
add_subdirectory(common)
foreach(kind sources preprocessors classifiers controllers sinks)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${kind}/CMakeLists.txt)
    add_subdirectory(${kind})
  endif()
endforeach()
