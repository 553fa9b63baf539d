# Thin wrapper over CMake. `make demo` and `make test` set up a fresh Debian 12 machine
# themselves (.ci/install-deps), build with -j2 and run.
BUILD ?= build
JOBS ?= 2
# -g1 (line tables, no variables): enough for profiles and sanitizer stacks, and a third less
# compile time than -g. KESTREL_PCH precompiles each target's heavy headers. A unity build
# compiles each library's sources in batches of 8 as one translation unit: the templates that
# every core file instantiates (json, fmt, std) are then compiled once a batch, not once a
# file. Measured on a clean -j2 build here: libkestrel 369 -> 183 s of CPU, the plugins 393 ->
# 246 s. Incremental work is better off without it (one edit rebuilds a batch): `cmake -S . -B
# build` alone sets neither.
FAST_BUILD = -DKESTREL_PCH=ON -DCMAKE_UNITY_BUILD=ON
CMAKE_FLAGS ?= -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O2 -g1 -DNDEBUG" \
  $(FAST_BUILD)

.PHONY: all deps build demo test test-unit test-asan test-tsan bench install schema clean

all: build

deps:
	bash .ci/install-deps

build: deps
	cmake -S . -B $(BUILD) $(CMAKE_FLAGS)
	cmake --build $(BUILD) -j$(JOBS)

demo: build
	$(BUILD)/bin/kestrel run graphs/cap_tracker.json

# Every test: the normal build, then the whole suite under ASan+UBSan, then the executor
# and accounting tests (worker threads, the monitor, the metrics server) under TSan.
test: test-unit test-asan test-tsan

test-unit: build
	cd $(BUILD) && ctest --output-on-failure --timeout 600 -j$(JOBS)

# Debug (assertions on, no optimisation) with line tables only, -g1: the sanitizers' stacks
# name file and line; objects are a fifth smaller than with -g (core/src/pipeline.cpp: 12.0
# against 15.0 MB), so links read less. Compile time is about the same at -O0 (29.8 s
# against 31.6 s of CPU for that file, within this machine's noise).
test-asan: deps
	cmake -S . -B build-asan -DCMAKE_BUILD_TYPE=Debug -DCMAKE_CXX_FLAGS_DEBUG="-g1" \
	  -DKESTREL_SANITIZE=address $(FAST_BUILD)
	cmake --build build-asan -j$(JOBS)
	# A test that fails is run once more: LeakSanitizer's stop-the-world tracer itself crashes
	# now and then at exit on a loaded machine ("Tracer caught signal 11", google/sanitizers
	# #1353), after a test passed. A real leak, error or failure fails both runs.
	cd build-asan && ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 \
	  UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1 \
	  ctest --output-on-failure --timeout 600 -j$(JOBS) --repeat until-pass:2

test-tsan: deps
	cmake -S . -B build-tsan -DCMAKE_BUILD_TYPE=RelWithDebInfo -DKESTREL_SANITIZE=thread \
	  -DCMAKE_CXX_FLAGS_RELWITHDEBINFO="-O1 -g1 -DNDEBUG" $(FAST_BUILD)
	cmake --build build-tsan -j$(JOBS) --target executor_test pool_test buffer_pool_test accounting_test \
	  live_params_test log_test dds_inbox_test dds_linger_test
	cd build-tsan && TSAN_OPTIONS=halt_on_error=1:second_deadlock_stack=1 \
	  ctest --output-on-failure --timeout 600 -L 'executor|accounting'

bench: build
	bash .ci/install-deps --bench
	bash tests/bench/passthrough.sh $(BUILD)
	bash tests/bench/cores.sh $(BUILD)
	bash tests/bench/table2_1.sh $(BUILD)
	bash tests/bench/table2_8.sh $(BUILD)
	bash tests/bench/stereo.sh $(BUILD)
	$(BUILD)/bin/mavlink_bench
	bash tests/bench/dds.sh $(BUILD)
	$(BUILD)/bin/cap_vs_loop

# Regenerates schemas/graph.schema.json from the node contracts (a test checks it).
schema: build
	$(BUILD)/bin/kestrel schema > schemas/graph.schema.json

install: build
	cmake --install $(BUILD) --prefix $(or $(PREFIX),/usr/local)

clean:
	rm -rf $(BUILD) build-asan build-tsan
