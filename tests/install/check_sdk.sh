#!/usr/bin/env bash
# The SDK as a user gets it: install Kestrel into a clean prefix, then against that prefix
# (not the build tree) build examples/first_plugin, examples/embed, a `kestrel new-plugin`
# skeleton and a plugin that calls more of OpenCV, run their graphs and tests with the
# installed runner, and check the output.
set -euo pipefail
build=$1 root=$2
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
prefix="$work/prefix"
cmake --install "$build" --prefix "$prefix" >/dev/null
kestrel="$prefix/bin/kestrel"
configure() {  # source build [cmake args...]
  local src=$1 dir=$2; shift 2
  cmake -S "$src" -B "$dir" -DCMAKE_PREFIX_PATH="$prefix" "$@" >"$dir.log" 2>&1 || { cat "$dir.log"; exit 1; }
  cmake --build "$dir" -j2 >>"$dir.log" 2>&1 || { cat "$dir.log"; exit 1; }
}
tests_pass() {  # build count what
  (cd "$1" && ctest --output-on-failure >"$1.ctest" 2>&1) || { cat "$1.ctest"; exit 1; }
  expect "$(cat "$1.ctest")" "100% tests passed, 0 tests failed out of $2" "$3"
}
release_by_default() {  # build what: configured without -DCMAKE_BUILD_TYPE, it is optimised
  grep -q "^CMAKE_BUILD_TYPE:STRING=Release$" "$1/CMakeCache.txt" || { echo "FAIL: $2 is not built as Release by default"; exit 1; }
}
expect() {  # text pattern what
  grep -qE "$2" <<<"$1" || { echo "FAIL: $3"; echo "$1"; exit 1; }
}

# 1. The first plugin, from its build folder, then installed beside Kestrel's own plugins;
# its harness test as the README shows it (`{}` params, the plugin folder from CMake).
configure "$root/examples/first_plugin" "$work/first"
release_by_default "$work/first" "examples/first_plugin"
tests_pass "$work/first" 2 "the first plugin's tests pass"
out=$("$kestrel" run "$root/examples/first_plugin/first_plugin.json" --plugin-path "$work/first/plugins" --log-level warn)
expect "$out" "^mix +blend +30 +30 " "blend ran 30 times"
expect "$out" "mix.mean = 128(\\.0+)?$" "blend's mean gray level is 128"
cmake --install "$work/first" >/dev/null
[[ -f "$prefix/lib/kestrel/plugins/first_plugin.so" ]] || { echo "FAIL: the plugin did not install beside Kestrel's"; exit 1; }
out=$("$kestrel" run "$root/examples/first_plugin/first_plugin.json" --log-level warn)
expect "$out" "mix.mean = 128" "the installed plugin is found without --plugin-path"
expect "$("$kestrel" plugins)" "^blend +first_plugin 1.0.0 " "kestrel plugins lists the new node"
expect "$("$kestrel" plugins blend)" "^blend +\\(plugin first_plugin 1.0.0" "kestrel plugins blend describes it"

# 2. Embedding the runtime.
configure "$root/examples/embed" "$work/embed" -DCMAKE_BUILD_TYPE=Release
out=$("$work/embed/embed" "$root/examples/embed/embed.json" camera.image)
expect "$out" "tapped camera.image: 25 frames, mean gray 127.50" "the tap saw every frame"
expect "$out" "node camera: 26 calls" "accounting totals are read"

# 3. A generated skeleton builds and passes its own test as generated.
"$kestrel" new-plugin gain_demo --dir "$work/skeleton" >/dev/null
configure "$work/skeleton" "$work/skeleton/build"
release_by_default "$work/skeleton/build" "the skeleton"
tests_pass "$work/skeleton/build" 2 "the skeleton's tests pass"
out=$("$kestrel" run "$work/skeleton/graphs/gain_demo.json" --plugin-path "$work/skeleton/build/plugins" --log-level warn)
expect "$out" "^gain_demo +gain_demo +100 +100 " "the skeleton's graph runs"
if "$kestrel" new-plugin gain_demo --dir "$work/skeleton" 2>/dev/null; then echo "FAIL: new-plugin overwrote files"; exit 1; fi

# 4. OPENCV names the modules a plugin calls beyond core: cv::Canny links with imgproc; a
# module that is not installed stops the configure with its name.
mkdir -p "$work/edges"
cat >"$work/edges/edges.cpp" <<'CPP'
#include <kestrel/plugin.hpp>
#include <opencv2/imgproc.hpp>
class Edges final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc("Canny edges of a gray image.");
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("edges");
  }
  void process(kestrel::Context& ctx) override {
    kestrel::Image out{cv::Mat(), "mono8"};
    cv::Canny(ctx.input<kestrel::Image>("image")->mat, out.mat, 50, 150);
    ctx.emit("edges", std::move(out));
  }
};
KESTREL_NODE(Edges, "edges");
CPP
cat >"$work/edges/CMakeLists.txt" <<'CMAKE'
cmake_minimum_required(VERSION 3.25)
project(edges VERSION 1.0.0 LANGUAGES CXX)
find_package(Kestrel 0.1 REQUIRED)
kestrel_add_plugin(edges SOURCES edges.cpp OPENCV ${EDGES_OPENCV})
CMAKE
configure "$work/edges" "$work/edges/build" -DEDGES_OPENCV=imgproc
expect "$("$kestrel" plugins --plugin-path "$work/edges/build/plugins")" "^edges +edges 1.0.0 " "a plugin calling cv::Canny builds with OPENCV imgproc"
# Without it, the README says, cv::Canny does not link (plugins link with --no-undefined).
cmake -S "$work/edges" -B "$work/edges/bare" -DCMAKE_PREFIX_PATH="$prefix" -DEDGES_OPENCV= >"$work/bare.log" 2>&1 || { cat "$work/bare.log"; exit 1; }
if cmake --build "$work/edges/bare" >>"$work/bare.log" 2>&1; then echo "FAIL: cv::Canny linked without OPENCV imgproc"; exit 1; fi
expect "$(cat "$work/bare.log")" "undefined reference to .cv::Canny" "without OPENCV imgproc cv::Canny does not link"
if cmake -S "$work/edges" -B "$work/edges/nosuch" -DCMAKE_PREFIX_PATH="$prefix" -DEDGES_OPENCV="imgproc;nosuchmodule" >"$work/nosuch.log" 2>&1; then
  echo "FAIL: an OpenCV module that does not exist was accepted"; exit 1
fi
expect "$(cat "$work/nosuch.log")" "OpenCV module 'nosuchmodule' is not" "a missing OpenCV module is named"
echo "sdk ok"
