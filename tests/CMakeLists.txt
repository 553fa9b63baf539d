find_package(GTest REQUIRED)

# Test-only nodes, loaded exactly as users' plugins are (not installed).
kestrel_add_plugin(kestrel_testnodes NO_INSTALL SOURCES
  plugins/testnodes/test_add.cpp
  plugins/testnodes/test_alloc.cpp
  plugins/testnodes/test_hold.cpp
  plugins/testnodes/test_log.cpp
  plugins/testnodes/test_counter.cpp
  plugins/testnodes/test_cv.cpp
  plugins/testnodes/test_gate.cpp
  plugins/testnodes/test_pass.cpp
  plugins/testnodes/test_reentrant.cpp
  plugins/testnodes/test_scale.cpp
  plugins/testnodes/test_serial.cpp
  plugins/testnodes/test_sink.cpp
  plugins/testnodes/test_slow.cpp
  plugins/testnodes/test_throw.cpp
  LINK opencv_imgproc)
kestrel_precompile(kestrel_testnodes <kestrel/plugin.hpp> <opencv2/imgproc.hpp>)

# Broken plugins, each alone in its folder, for the registry's error paths.
set(KESTREL_BAD_PLUGIN_DIR ${CMAKE_CURRENT_BINARY_DIR}/bad_plugins)
kestrel_add_plugin(wrong_abi NO_INSTALL SOURCES plugins/bad/wrong_abi.cpp
  OUTPUT_DIRECTORY ${KESTREL_BAD_PLUGIN_DIR}/wrong_abi)
kestrel_add_plugin(duplicate_node NO_INSTALL SOURCES plugins/bad/duplicate_node.cpp
  OUTPUT_DIRECTORY ${KESTREL_BAD_PLUGIN_DIR}/duplicate_node)
kestrel_add_plugin(no_nodes NO_INSTALL SOURCES plugins/bad/no_nodes.cpp
  OUTPUT_DIRECTORY ${KESTREL_BAD_PLUGIN_DIR}/no_nodes)
# wrong_abi defines its own entry beside the generated one: two translation units, never one.
set_target_properties(wrong_abi duplicate_node no_nodes PROPERTIES UNITY_BUILD OFF)
add_library(not_a_plugin MODULE plugins/bad/not_a_plugin.cpp)
set_target_properties(not_a_plugin PROPERTIES PREFIX ""
  LIBRARY_OUTPUT_DIRECTORY ${KESTREL_BAD_PLUGIN_DIR}/not_a_plugin)

set(KESTREL_TEST_DEFINES
  KESTREL_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  KESTREL_BAD_PLUGIN_DIR="${KESTREL_BAD_PLUGIN_DIR}"
  KESTREL_RUNNER="$<TARGET_FILE:kestrel>")

# Seconds a single test may take before ctest kills it.
set(KESTREL_TEST_TIMEOUT 180)

# What every unit test links: the helpers of test_util.hpp, compiled once for all of them.
add_library(kestrel_test_util STATIC unit/test_util.cpp)
target_link_libraries(kestrel_test_util PUBLIC kestrel_core GTest::gmock GTest::gtest)
# Under LeakSanitizer a test that loads every plugin crashed at exit ("Tracer caught signal
# 11"): cv::dnn's libraries (libprotobuf, libgfortran, libGLdispatch) brought the libraries
# with thread-local storage that the plugins pull in by dlopen past glibc's spare slots, glibc
# grew the threads' TLS vectors, and LeakSanitizer then read a stale one. Loaded with the test
# binary instead (the OpenCV modules the plugins link, and with them GDAL, FFmpeg, protobuf),
# their TLS is set up at start. --no-as-needed: the tests call nothing of them themselves.
if(KESTREL_SANITIZE STREQUAL "address")
  target_link_libraries(kestrel_test_util PUBLIC
    -Wl,--no-as-needed opencv_dnn opencv_videoio opencv_imgcodecs -Wl,--as-needed)
endif()
target_compile_definitions(kestrel_test_util PUBLIC ${KESTREL_TEST_DEFINES}
  $<$<BOOL:${KESTREL_SANITIZE}>:KESTREL_SANITIZED>)
# With KESTREL_PCH the tests share one precompiled header (gtest, gmock and the core's). The
# library and the tests are built with the compiler's default code model (PIE on Debian), not
# the project's -fPIC, so that the header precompiled for one is valid for the others.
set_target_properties(kestrel_test_util PROPERTIES POSITION_INDEPENDENT_CODE OFF)
kestrel_precompile(kestrel_test_util <gmock/gmock.h> <gtest/gtest.h> <kestrel/plugin.hpp>
  <kestrel/testing.hpp> <nlohmann/json.hpp> <filesystem> <fstream> <thread>)

function(kestrel_unit_test name)
  set(src unit/${name}.cpp)
  if(name MATCHES "_fuzz_test$")
    set(src fuzz/${name}.cpp)
  endif()
  add_executable(${name} ${src})
  set_target_properties(${name} PROPERTIES POSITION_INDEPENDENT_CODE OFF)
  target_link_libraries(${name} PRIVATE kestrel_test_util GTest::gtest_main)
  if(KESTREL_PCH)
    target_precompile_headers(${name} REUSE_FROM kestrel_test_util)
  endif()
  add_dependencies(${name} kestrel_testnodes wrong_abi duplicate_node no_nodes not_a_plugin kestrel)
  # The executor and accounting tests run on the test nodes alone, so the TSan build, which
  # builds only them, skips the mission plugins.
  if(NOT ARGV1 MATCHES "^(executor|accounting)$")
    add_dependencies(${name} kestrel_sources kestrel_preprocessors kestrel_classifiers
      kestrel_controllers kestrel_sinks)
  endif()
  # CPU-share checks need the machine to themselves: a test beside them would take its cores.
  set(serial FALSE)
  if(ARGV1 STREQUAL "accounting")
    set(serial TRUE)
  endif()
  # A hang fails in minutes, not at CI's limit. The mission tests train models, minutes long
  # in the Debug sanitizer build.
  set(timeout ${KESTREL_TEST_TIMEOUT})
  if(ARGV1 STREQUAL "mission")
    set(timeout 900)
  endif()
  if(KESTREL_SANITIZE STREQUAL "address")
    # Under ASan one test a program, its cases run in one process: each process start costs
    # 0.6 s of CPU there (the loader relocating the 252 libraries the test programs link under
    # the sanitizers, see kestrel_test_util, and LeakSanitizer's scan at exit), which over 534
    # cases was half of the ASan tests' time (400 s against 205 s, -j2, on the development VM).
    # `--gtest_filter` picks cases, as `ctest -R` does in the other builds. A hang still fails
    # in minutes: a program's timeout is that of three cases (9 minutes), or a mission case's.
    math(EXPR program_timeout "${KESTREL_TEST_TIMEOUT} * 3")
    if(timeout LESS program_timeout)
      set(timeout ${program_timeout})
    endif()
    add_test(NAME ${name} COMMAND ${name} WORKING_DIRECTORY ${CMAKE_CURRENT_BINARY_DIR})
    set_tests_properties(${name} PROPERTIES LABELS ${ARGV1} RUN_SERIAL ${serial}
      TIMEOUT ${timeout})
  else()
    gtest_discover_tests(${name} DISCOVERY_TIMEOUT 60
      PROPERTIES LABELS ${ARGV1} RUN_SERIAL ${serial} TIMEOUT ${timeout})
  endif()
endfunction()
include(GoogleTest)

kestrel_unit_test(spec_test unit)
kestrel_unit_test(graph_test unit)
kestrel_unit_test(log_test executor)
# A capturing sink in the test's own default logger (log_capture.hpp): spdlog's registry is
# libspdlog's, shared with libkestrel.
target_link_libraries(log_test PRIVATE spdlog::spdlog)
kestrel_unit_test(registry_test unit)
kestrel_unit_test(executor_test executor)
kestrel_unit_test(pool_test executor)
kestrel_unit_test(cli_test cli)
kestrel_unit_test(accounting_test accounting)
kestrel_unit_test(buffer_pool_test executor)
kestrel_unit_test(live_params_test executor)
# The DDS subscriber's hand-off between threads: header-only, so it runs under TSan with the
# executor tests without Cyclone DDS or the plugins.
kestrel_unit_test(dds_inbox_test executor)
target_include_directories(dds_inbox_test PRIVATE ${PROJECT_SOURCE_DIR}/plugins/common/include)
# The DDS publisher's bounded batching: header-only too, its thread under TSan.
kestrel_unit_test(dds_linger_test executor)
target_include_directories(dds_linger_test PRIVATE ${PROJECT_SOURCE_DIR}/plugins/common/include)
kestrel_unit_test(harness_test unit)
kestrel_unit_test(preprocessors_test unit)
kestrel_unit_test(saliency_test unit)
target_link_libraries(saliency_test PRIVATE kestrel_vision)
kestrel_unit_test(device_test unit)
target_link_libraries(device_test PRIVATE kestrel_vision)
kestrel_unit_test(graph_fuzz_test fuzz)
kestrel_unit_test(vision_test unit)
kestrel_unit_test(sources_test unit)
kestrel_unit_test(mission_nodes_test unit)
kestrel_unit_test(cap_mission_test mission)
kestrel_unit_test(allocations_test unit)
kestrel_unit_test(crack_preprocessors_test unit)
target_link_libraries(crack_preprocessors_test PRIVATE kestrel_vision)
kestrel_unit_test(crack_segmenter_test unit)
target_link_libraries(crack_segmenter_test PRIVATE kestrel_vision)
kestrel_unit_test(crack_source_test unit)
target_link_libraries(crack_source_test PRIVATE kestrel_vision)
kestrel_unit_test(segmentation_score_test unit)
kestrel_unit_test(inspection_nodes_test unit)
kestrel_unit_test(target_nodes_test unit)
target_link_libraries(target_nodes_test PRIVATE kestrel_vision)
kestrel_unit_test(crack_mission_test mission)
kestrel_unit_test(plugin_contracts_test unit)
kestrel_unit_test(mavlink_test unit)
kestrel_unit_test(dds_test unit)
target_link_libraries(dds_test PRIVATE kestrel_dds)
kestrel_unit_test(dds_mission_test unit)
add_executable(udp_relay interop/udp_relay.cpp)
add_dependencies(dds_mission_test udp_relay)
target_compile_definitions(dds_mission_test PRIVATE KESTREL_UDP_RELAY="$<TARGET_FILE:udp_relay>")
# The interop peer: eProsima Fast DDS, its C++ types made by fastddsgen from the same IDL as
# the DDS nodes' (generated code: its warnings are not ours).
find_package(fastrtps REQUIRED)
find_program(KESTREL_FASTDDSGEN fastddsgen REQUIRED)
set(_fastdds_gen ${CMAKE_CURRENT_BINARY_DIR}/fastdds_gen)
set(_fastdds_idl ${PROJECT_SOURCE_DIR}/plugins/common/idl/ros2_msgs.idl)
set(_fastdds_out ${_fastdds_gen}/ros2_msgs.cxx ${_fastdds_gen}/ros2_msgsPubSubTypes.cxx)
add_custom_command(OUTPUT ${_fastdds_out} ${_fastdds_gen}/ros2_msgs.h
  ${_fastdds_gen}/ros2_msgsPubSubTypes.h
  COMMAND ${CMAKE_COMMAND} -E make_directory ${_fastdds_gen}
  COMMAND ${KESTREL_FASTDDSGEN} -replace -d ${_fastdds_gen} ${_fastdds_idl} > /dev/null
  DEPENDS ${_fastdds_idl}
  COMMENT "fastddsgen: ROS 2 messages for the Fast DDS interop peer")
add_executable(fastdds_peer interop/fastdds_peer.cpp ${_fastdds_out})
set_source_files_properties(${_fastdds_out} PROPERTIES COMPILE_OPTIONS -w)
set_target_properties(fastdds_peer PROPERTIES UNITY_BUILD OFF)
target_include_directories(fastdds_peer PRIVATE ${_fastdds_gen})
target_link_libraries(fastdds_peer PRIVATE fastrtps fastcdr)
kestrel_unit_test(dds_interop_test unit)
add_dependencies(dds_interop_test fastdds_peer)
target_compile_definitions(dds_interop_test PRIVATE FASTDDS_PEER="$<TARGET_FILE:fastdds_peer>")
kestrel_unit_test(stereo_test unit)
kestrel_unit_test(stereo_mission_test mission)
target_link_libraries(stereo_test PRIVATE kestrel_vision opencv_imgproc)
target_link_libraries(mavlink_test PRIVATE kestrel_link)
kestrel_unit_test(odometry_test unit)
target_link_libraries(odometry_test PRIVATE kestrel_vision)
kestrel_unit_test(stereo_source_test unit)
target_link_libraries(stereo_source_test PRIVATE kestrel_vision opencv_imgcodecs opencv_calib3d)
target_link_libraries(inspection_nodes_test PRIVATE opencv_imgcodecs)
foreach(t vision_test sources_test mission_nodes_test cap_mission_test allocations_test)
  target_link_libraries(${t} PRIVATE kestrel_vision opencv_imgcodecs)
endforeach()
target_link_libraries(sources_test PRIVATE spdlog::spdlog)  # log_capture.hpp
target_link_libraries(accounting_test PRIVATE PkgConfig::HTTPLIB)
target_link_libraries(live_params_test PRIVATE PkgConfig::HTTPLIB)

# The cnn node on committed tiny models; CnnTool.TrainTinyModel trains a fresh one with
# tools/train_cnn.py (seconds) and runs CnnParity on it. It skips (77) where /usr/bin/python3
# has no torch.
kestrel_unit_test(cnn_test unit)
target_link_libraries(cnn_test PRIVATE kestrel_vision opencv_dnn opencv_imgcodecs opencv_imgproc)
add_test(NAME CnnTool.TrainTinyModel
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/tools/train_cnn_tiny.sh ${PROJECT_SOURCE_DIR}
    $<TARGET_FILE:cnn_test> ${CMAKE_CURRENT_BINARY_DIR}/cnn_tiny)
set_tests_properties(CnnTool.TrainTinyModel PROPERTIES LABELS unit TIMEOUT 120
  SKIP_RETURN_CODE 77)
# The circle-target CNN (train_cnn.py --arch circle, selective kernels) the same way: the
# k10/k4/k3 models, then CnnCircle and CnnParity on them through the `patches` input.
add_test(NAME CnnTool.TrainCircleModel
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/tools/train_circle_cnn_tiny.sh ${PROJECT_SOURCE_DIR}
    $<TARGET_FILE:cnn_test> ${CMAKE_CURRENT_BINARY_DIR}/cnn_circle_tiny)
set_tests_properties(CnnTool.TrainCircleModel PROPERTIES LABELS unit TIMEOUT 180
  SKIP_RETURN_CODE 77)

# The benchmarks time optimised code: a sanitizer build has no use for them.
if(NOT KESTREL_SANITIZE)
  add_subdirectory(bench)
endif()

# Graph files against the committed schema, with ajv (installed by .ci/install-deps).
set(KESTREL_AJV ${PROJECT_SOURCE_DIR}/build/tools/node_modules/.bin/ajv CACHE FILEPATH "ajv-cli")
add_test(NAME Schema.GraphFilesValidate
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/graphs/check_schema.sh ${PROJECT_SOURCE_DIR} ${KESTREL_AJV})
set_tests_properties(Schema.GraphFilesValidate PROPERTIES LABELS core)

# Every shipped graph runs as it is, but for the runner arguments KESTREL_GRAPH_ARGS_<name>
# adds. Under sanitizers (a Debug build, ten times slower) the crack data set is written with
# 40 patches a seed and the inspection runs 20 of its 200 frames.
if(KESTREL_SANITIZE)
  set(KESTREL_GRAPH_ARGS_make_crack_dataset --frames 40)
  set(KESTREL_GRAPH_ARGS_crack_inspection --frames 20)
  set(KESTREL_GRAPH_ARGS_make_target_dataset --frames 100)
endif()
# The MAVLink bridge is paced at 30 fps: uncapped here, and 100 of its 300 frames.
set(KESTREL_GRAPH_ARGS_mavlink_bridge --set executor.max_fps=0 --frames 100)
# The stereo graphs render and match 672x376 pairs: 30 frames here (5 under sanitizers); the
# closed loops are flown whole by StereoMission.* at a quarter of the pixels, the landmark
# graph by tests/bench/stereo.sh.
set(KESTREL_GRAPH_ARGS_stereo_avoidance --frames 30)
set(KESTREL_GRAPH_ARGS_stereo_yaw --frames 30)
set(KESTREL_GRAPH_ARGS_landmark_odometry --frames 30)
if(KESTREL_SANITIZE)
  set(KESTREL_GRAPH_ARGS_stereo_avoidance --frames 5)
  set(KESTREL_GRAPH_ARGS_stereo_yaw --frames 5)
  set(KESTREL_GRAPH_ARGS_landmark_odometry --frames 5)
endif()
# The circle graph is paced at 10 fps: uncapped here, and 60 of its 200 frames.
set(KESTREL_GRAPH_ARGS_circle_targets --set executor.max_fps=0 --frames 60)
file(GLOB KESTREL_SHIPPED_GRAPHS ${PROJECT_SOURCE_DIR}/graphs/*.json)
foreach(graph ${KESTREL_SHIPPED_GRAPHS})
  get_filename_component(name ${graph} NAME_WE)
  # The split cap mission's two halves wait for each other: DdsSplitMission.* runs them as a
  # pair, each in its own process, on a domain of its own.
  if(name MATCHES "^cap_(drone|ground)$")
    continue()
  endif()
  add_test(NAME Graphs.${name}
    COMMAND kestrel run ${graph} --log-level warn ${KESTREL_GRAPH_ARGS_${name}})
  set_tests_properties(Graphs.${name} PROPERTIES LABELS graphs)
endforeach()
# Under sanitizers the full training (graphs/train_cap_glvq.json, also run by
# CapMission.RetrainingFromTheGraphs...) is not run: Debug Eigen makes it three minutes long.
# The training code and the glvq_train node run under them on small data (vision_test,
# mission_nodes_test).
if(KESTREL_SANITIZE)
  set_tests_properties(Graphs.train_cap_glvq PROPERTIES DISABLED TRUE)
endif()
# The data-set graph writes data/cap, which the training and evaluation graphs read.
set_tests_properties(Graphs.make_cap_dataset PROPERTIES FIXTURES_SETUP cap_dataset)
set_tests_properties(Graphs.train_cap_glvq Graphs.eval_cap_glvq PROPERTIES FIXTURES_REQUIRED cap_dataset)
# The crack data-set graph writes data/crack, which the CNN evaluation graph reads.
set_tests_properties(Graphs.make_crack_dataset PROPERTIES FIXTURES_SETUP crack_dataset)
if(TEST Graphs.eval_crack_cnn)
  set_tests_properties(Graphs.eval_crack_cnn PROPERTIES FIXTURES_REQUIRED crack_dataset)
endif()
# The target data-set graph writes data/targets, which the circle CNN's evaluation reads.
set_tests_properties(Graphs.make_target_dataset PROPERTIES FIXTURES_SETUP target_dataset)
set_tests_properties(Graphs.eval_circle_cnn PROPERTIES FIXTURES_REQUIRED target_dataset)

# cmake --install into a fresh prefix gives a runner that works on its own.
add_test(NAME Install.RunnerWorksFromPrefix
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/install/check_install.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
set_tests_properties(Install.RunnerWorksFromPrefix PROPERTIES LABELS install)

# --report against schemas/report.schema.json, and the HTML page in headless Chromium.
add_test(NAME Report.SchemaAndBrowser
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/graphs/check_report.sh ${PROJECT_SOURCE_DIR} $<TARGET_FILE:kestrel> ${KESTREL_AJV})
set_tests_properties(Report.SchemaAndBrowser PROPERTIES LABELS report SKIP_REGULAR_EXPRESSION "SKIP browser check")

# Under sanitizers, not the tests whose time goes to code the sanitizers do not instrument:
# PyTorch training (the cnn node itself runs under them in cnn_test on the committed models),
# ajv on the graph files, Chromium on the report (the runner's --report is in Graphs.* and
# cli_test).
if(KESTREL_SANITIZE)
  set_tests_properties(CnnTool.TrainTinyModel CnnTool.TrainCircleModel Schema.GraphFilesValidate
    Report.SchemaAndBrowser PROPERTIES DISABLED TRUE)
endif()

# The installed SDK: examples and a generated skeleton built against a clean prefix. Not under
# sanitizers: the examples are built without them and cannot link a sanitized libkestrel.
if(NOT KESTREL_SANITIZE)
  add_test(NAME Install.SdkBuildsExamplesAndSkeleton
    COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/install/check_sdk.sh ${PROJECT_BINARY_DIR} ${PROJECT_SOURCE_DIR})
  set_tests_properties(Install.SdkBuildsExamplesAndSkeleton PROPERTIES LABELS install TIMEOUT 600)
endif()

# Embedding the runtime, built in this tree.
add_subdirectory(${PROJECT_SOURCE_DIR}/examples/embed ${PROJECT_BINARY_DIR}/examples/embed)
add_test(NAME Examples.Embed COMMAND embed ${PROJECT_SOURCE_DIR}/examples/embed/embed.json camera.image)
set_tests_properties(Examples.Embed PROPERTIES LABELS examples
  PASS_REGULAR_EXPRESSION "tapped camera.image: 25 frames, mean gray 127.50")

# Every script test without its own TIMEOUT gets the default one.
get_property(kestrel_script_tests DIRECTORY PROPERTY TESTS)
foreach(t ${kestrel_script_tests})
  get_test_property(${t} TIMEOUT has_timeout)
  if(NOT has_timeout)
    set_tests_properties(${t} PROPERTIES TIMEOUT ${KESTREL_TEST_TIMEOUT})
  endif()
endforeach()
