# One shared object per folder; shared vision helpers would live in plugins/common.
foreach(kind sources preprocessors classifiers controllers sinks)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${kind}/CMakeLists.txt)
    add_subdirectory(${kind})
  endif()
endforeach()
