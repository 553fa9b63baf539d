#include "kestrel/skeleton.hpp"

#include <fstream>
#include <regex>

#include "kestrel/error.hpp"
#include "kestrel/report.hpp"

namespace kestrel {

namespace {

std::string fill(std::string text, const std::string& name) {
  for (std::size_t at; (at = text.find("@NAME@")) != std::string::npos;) text.replace(at, 6, name);
  return text;
}

const char* kCMake = R"(cmake_minimum_required(VERSION 3.25)
project(@NAME@ VERSION 0.1.0 LANGUAGES CXX)

# Without -DCMAKE_BUILD_TYPE, CMake builds unoptimised: a plugin is built for speed unless told.
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Debug, Release, RelWithDebInfo or MinSizeRel" FORCE)
endif()

find_package(Kestrel 0.1 REQUIRED)

# The plugin: one shared object with the node(s) in src/. Kestrel::core brings opencv_core;
# nodes that call more of OpenCV name the modules, e.g. OPENCV imgproc features2d, and other
# libraries go after LINK.
kestrel_add_plugin(@NAME@ SOURCES src/@NAME@.cpp)

# Its test, on Kestrel's single-node harness. PLUGIN_DIR is absolute: ctest runs the test in
# the build folder.
enable_testing()
find_package(GTest REQUIRED)
add_executable(@NAME@_test tests/@NAME@_test.cpp)
target_link_libraries(@NAME@_test PRIVATE Kestrel::core GTest::gtest GTest::gtest_main)
target_compile_definitions(@NAME@_test PRIVATE PLUGIN_DIR="$<TARGET_FILE_DIR:@NAME@>")
add_dependencies(@NAME@_test @NAME@)
include(GoogleTest)
gtest_discover_tests(@NAME@_test)
)";

const char* kNode = R"(#include <kestrel/plugin.hpp>

// @NAME@: multiplies every pixel by `gain` (saturating). Replace with your own processing.
class Node_@NAME@ final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc("Multiplies every pixel by gain, saturating at the type's maximum.\n"
          "  {\"id\": \"@NAME@\", \"type\": \"@NAME@\", \"params\": {\"gain\": 2.0},\n"
          "   \"inputs\": {\"image\": \"camera.image\"}}");
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("image");
    s.param<double>("gain", 1.0, "factor applied to every pixel").range(0.0, 10.0);
  }
  void configure(const kestrel::Params& p) override { gain_ = p.get<double>("gain"); }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    kestrel::Image out{cv::Mat(), in->encoding};
    in->mat.convertTo(out.mat, -1, gain_);
    ctx.emit("image", std::move(out));
  }

 private:
  double gain_ = 1.0;
};
KESTREL_NODE(Node_@NAME@, "@NAME@");
)";

const char* kTest = R"(#include <gtest/gtest.h>

#include <kestrel/testing.hpp>
#include <kestrel/types.hpp>

TEST(@NAME@, DoublesPixels) {
  kestrel::testing::Harness h("@NAME@", {{"gain", 2.0}}, {PLUGIN_DIR});
  h.input("image", kestrel::Image{cv::Mat(4, 4, CV_8UC1, cv::Scalar(10)), "mono8"});
  h.process();
  auto out = h.outputs<kestrel::Image>("image");
  ASSERT_EQ(out.size(), 1u);
  EXPECT_EQ(out[0]->mat.at<unsigned char>(3, 3), 20);
}

TEST(@NAME@, SaturatesAndChecksItsRange) {
  kestrel::testing::Harness h("@NAME@", {{"gain", 10.0}}, {PLUGIN_DIR});
  h.input("image", kestrel::Image{cv::Mat(1, 1, CV_8UC1, cv::Scalar(100)), "mono8"});
  h.process();
  EXPECT_EQ(h.outputs<kestrel::Image>("image")[0]->mat.at<unsigned char>(0, 0), 255);
  EXPECT_THROW(kestrel::testing::Harness("@NAME@", {{"gain", 11.0}}, {PLUGIN_DIR}), kestrel::Error);
}
)";

const char* kGraph = R"({
  "name": "@NAME@",
  "nodes": [
    {"id": "camera", "type": "test_pattern", "params": {"width": 176, "height": 144, "count": 100}},
    {"id": "@NAME@", "type": "@NAME@", "params": {"gain": 2.0}, "inputs": {"image": "camera.image"}}
  ]
}
)";

const char* kReadme = R"(# @NAME@

A Kestrel plugin. Build and test against an installed Kestrel:

    cmake -S . -B build -DCMAKE_PREFIX_PATH=/path/to/kestrel
    cmake --build build -j2
    (cd build && ctest)
    kestrel run graphs/@NAME@.json --plugin-path build/plugins

`cmake --install build` puts @NAME@.so in Kestrel's plugin folder; the runner then finds it
without --plugin-path. `kestrel plugins` lists its contract.
)";

}  // namespace

std::vector<std::filesystem::path> write_plugin_skeleton(const std::string& name,
                                                         const std::filesystem::path& dir) {
  if (!std::regex_match(name, std::regex("[a-z_][a-z0-9_]*"))) {
    throw Error(ErrorCode::kUsage,
                "plugin name '" + name + "' must be lower case letters, digits and _");
  }
  const std::vector<std::pair<std::filesystem::path, const char*>> files = {
      {"CMakeLists.txt", kCMake},
      {"src/" + name + ".cpp", kNode},
      {"tests/" + name + "_test.cpp", kTest},
      {"graphs/" + name + ".json", kGraph},
      {"README.md", kReadme}};
  for (const auto& [rel, text] : files) {  // check everything before writing anything
    if (std::filesystem::exists(dir / rel)) {
      throw Error(ErrorCode::kIo,
                  "'" + (dir / rel).string() + "' exists already; nothing was written");
    }
  }
  std::vector<std::filesystem::path> written;
  for (const auto& [rel, text] : files) {
    std::filesystem::create_directories((dir / rel).parent_path());
    write_file(dir / rel, fill(text, name));
    written.push_back(dir / rel);
  }
  return written;
}

}  // namespace kestrel
