#!/usr/bin/env bash
# The SDK as a user gets it: install Kestrel into a clean prefix, then against that prefix
# (not the build tree) build examples/first_plugin, examples/embed and a `kestrel new-plugin`
# skeleton, run their graphs and tests with the installed runner, and check the output.
set -euo pipefail
build=$1 root=$2
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
prefix="$work/prefix"
cmake --install "$build" --prefix "$prefix" >/dev/null
kestrel="$prefix/bin/kestrel"
configure() { cmake -S "$1" -B "$2" -DCMAKE_PREFIX_PATH="$prefix" -DCMAKE_BUILD_TYPE=Release >"$2.log" 2>&1 || { cat "$2.log"; exit 1; }
              cmake --build "$2" -j2 >>"$2.log" 2>&1 || { cat "$2.log"; exit 1; }; }
expect() {  # text pattern what
  grep -qE "$2" <<<"$1" || { echo "FAIL: $3"; echo "$1"; exit 1; }
}

# 1. The first plugin, from its build folder, then installed beside Kestrel's own plugins.
configure "$root/examples/first_plugin" "$work/first"
out=$("$kestrel" run "$root/examples/first_plugin/first_plugin.json" --plugin-path "$work/first/plugins" --log-level warn)
expect "$out" "^mix +blend +30 +30 " "blend ran 30 times"
expect "$out" "mix.mean = 128(\\.0+)?$" "blend's mean gray level is 128"
cmake --install "$work/first" >/dev/null
[[ -f "$prefix/lib/kestrel/plugins/first_plugin.so" ]] || { echo "FAIL: the plugin did not install beside Kestrel's"; exit 1; }
out=$("$kestrel" run "$root/examples/first_plugin/first_plugin.json" --log-level warn)
expect "$out" "mix.mean = 128" "the installed plugin is found without --plugin-path"
expect "$("$kestrel" plugins)" "^blend +\\(plugin first_plugin 1.0.0" "kestrel plugins lists the new node"

# 2. Embedding the runtime.
configure "$root/examples/embed" "$work/embed"
out=$("$work/embed/embed" "$root/examples/embed/embed.json" camera.image)
expect "$out" "tapped camera.image: 25 frames, mean gray 127.50" "the tap saw every frame"
expect "$out" "node camera: 26 calls" "accounting totals are read"

# 3. A generated skeleton builds and passes its own test as generated.
"$kestrel" new-plugin gain_demo --dir "$work/skeleton" >/dev/null
configure "$work/skeleton" "$work/skeleton/build"
(cd "$work/skeleton/build" && ctest --output-on-failure >"$work/skeleton.ctest" 2>&1) || { cat "$work/skeleton.ctest"; exit 1; }
expect "$(cat "$work/skeleton.ctest")" "100% tests passed, 0 tests failed out of 2" "the skeleton's tests pass"
out=$("$kestrel" run "$work/skeleton/graphs/gain_demo.json" --plugin-path "$work/skeleton/build/plugins" --log-level warn)
expect "$out" "^gain_demo +gain_demo +100 +100 " "the skeleton's graph runs"
if "$kestrel" new-plugin gain_demo --dir "$work/skeleton" 2>/dev/null; then echo "FAIL: new-plugin overwrote files"; exit 1; fi
echo "sdk ok"
