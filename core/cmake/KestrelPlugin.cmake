# kestrel_add_plugin(NAME SOURCES src... [VERSION v] [OPENCV modules...] [LINK libs...]
#                    [NO_INSTALL] [OUTPUT_DIRECTORY dir] [INSTALL_DESTINATION dir])
#
# Builds one plugin shared object from node sources (each with its KESTREL_NODE line): hidden
# visibility so only the plugin's entry is exported, the generated KESTREL_PLUGIN entry, the
# link to Kestrel::core (which brings opencv_core), and an install rule into the folder the
# runner searches.
#   OPENCV   the OpenCV modules the nodes call beyond core, by short name: imgproc for
#            cv::Canny, imgcodecs, videoio, features2d, dnn, ... any module of the installed
#            OpenCV (Debian's libopencv-dev has them all); a missing one stops the configure
#            with its name.
#   LINK     anything else the plugin links: CMake targets (Kestrel::vision, Eigen3::Eigen)
#            or library names.
#   VERSION  the plugin's version (default: the project's).
set(_KESTREL_PLUGIN_DIR ${CMAKE_CURRENT_LIST_DIR})

function(kestrel_add_plugin name)
  cmake_parse_arguments(ARG "NO_INSTALL" "VERSION;OUTPUT_DIRECTORY;INSTALL_DESTINATION"
    "SOURCES;LINK;OPENCV" ${ARGN})
  if(NOT ARG_SOURCES)
    message(FATAL_ERROR "kestrel_add_plugin(${name}): SOURCES is required")
  endif()
  if(ARG_UNPARSED_ARGUMENTS)
    message(FATAL_ERROR "kestrel_add_plugin(${name}): unknown arguments ${ARG_UNPARSED_ARGUMENTS}"
      " (keywords: SOURCES VERSION OPENCV LINK NO_INSTALL OUTPUT_DIRECTORY INSTALL_DESTINATION)")
  endif()
  set(opencv_libs)
  if(ARG_OPENCV)
    find_package(OpenCV QUIET COMPONENTS ${ARG_OPENCV})
    foreach(module ${ARG_OPENCV})
      if(NOT TARGET opencv_${module})
        message(FATAL_ERROR "kestrel_add_plugin(${name}): OpenCV module '${module}' is not "
          "installed (OpenCV ${OpenCV_VERSION} at '${OpenCV_DIR}')")
      endif()
      list(APPEND opencv_libs opencv_${module})
    endforeach()
  endif()
  if(NOT ARG_VERSION)
    set(ARG_VERSION "${PROJECT_VERSION}")
  endif()
  if(NOT ARG_VERSION)
    set(ARG_VERSION "0.0.0")
  endif()
  set(KESTREL_ENTRY_NAME ${name})
  set(KESTREL_ENTRY_VERSION ${ARG_VERSION})
  set(entry ${CMAKE_CURRENT_BINARY_DIR}/${name}_plugin_entry.cpp)
  configure_file(${_KESTREL_PLUGIN_DIR}/plugin_entry.cpp.in ${entry} @ONLY)
  add_library(${name} MODULE ${ARG_SOURCES} ${entry})
  target_link_libraries(${name} PRIVATE Kestrel::core ${opencv_libs} ${ARG_LINK})
  set(out_dir ${ARG_OUTPUT_DIRECTORY})
  if(NOT out_dir AND DEFINED KESTREL_PLUGIN_OUTPUT_DIR)
    set(out_dir ${KESTREL_PLUGIN_OUTPUT_DIR})
  endif()
  if(NOT out_dir)
    set(out_dir ${CMAKE_BINARY_DIR}/plugins)
  endif()
  set_target_properties(${name} PROPERTIES
    PREFIX "" OUTPUT_NAME ${name}
    CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON
    LIBRARY_OUTPUT_DIRECTORY ${out_dir})
  # Catch a missing symbol at link time rather than at load time; sanitizer runtimes are
  # provided by the executable, so they are left undefined there.
  if(NOT KESTREL_SANITIZE AND NOT CMAKE_CXX_FLAGS MATCHES "sanitize")
    target_link_options(${name} PRIVATE -Wl,--no-undefined)
  endif()
  # Out of tree (find_package(Kestrel)) the plugin installs into the Kestrel install's own
  # plugin folder, which its runner searches; in tree, under the install prefix.
  if(NOT ARG_NO_INSTALL)
    if(ARG_INSTALL_DESTINATION)
      set(dest ${ARG_INSTALL_DESTINATION})
    elseif(DEFINED KESTREL_PREFIX)
      set(dest ${KESTREL_PREFIX}/${KESTREL_PLUGIN_SUBDIR})
    elseif(DEFINED KESTREL_PLUGIN_SUBDIR)
      set(dest ${KESTREL_PLUGIN_SUBDIR})
    else()
      set(dest lib/kestrel/plugins)
    endif()
    install(TARGETS ${name} LIBRARY DESTINATION ${dest})
  endif()
endfunction()
