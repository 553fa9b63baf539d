#!/usr/bin/env bash
# Installs the build tree into a fresh prefix and checks that the installed runner works on
# its own: it runs from the prefix, finds libkestrel through its rpath, reports its version,
# loads plugins from a --plugin-path, and runs the cap mission on its installed plugins.
set -euo pipefail
build=$1
root=$2
prefix=$(mktemp -d)
trap 'rm -rf "$prefix"' EXIT
cmake --install "$build" --prefix "$prefix" >/dev/null
for f in bin/kestrel include/kestrel/plugin.hpp lib/cmake/Kestrel/KestrelConfig.cmake \
         lib/cmake/Kestrel/KestrelConfigVersion.cmake lib/cmake/Kestrel/KestrelPlugin.cmake; do
  [[ -e "$prefix/$f" ]] || { echo "FAIL: $f was not installed"; exit 1; }
done
ls "$prefix"/lib/libkestrel.so* >/dev/null
"$prefix/bin/kestrel" --version | grep -q "kestrel 0.1.0 (plugin ABI 6)"
# The test nodes are not installed, so validating a test graph needs their folder.
if "$prefix/bin/kestrel" validate "$root/tests/graphs/chain.json" 2>/dev/null; then
  echo "FAIL: the installed runner found test nodes it should not have"; exit 1
fi
"$prefix/bin/kestrel" run "$root/tests/graphs/chain.json" --log-level warn \
  --plugin-path "$build/lib/kestrel/plugins" | grep -qE "^out +test_sink +50 "
# The installed mission plugins find libkestrel_vision through their own rpath.
[[ -e "$prefix/include/kestrel/vision/types.hpp" ]] || { echo "FAIL: vision headers missing"; exit 1; }
"$prefix/bin/kestrel" run "$root/graphs/cap_tracker.json" --frames 20 --log-level warn \
  | grep -qE "^glvq +glvq +20 "
echo "install ok: $prefix"
