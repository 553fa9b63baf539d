// The unit costs the executors are built from, measured on this machine.
#include <benchmark/benchmark.h>
#include <time.h>

#include <atomic>
#include <cstdlib>
#include <kestrel/clock.hpp>
#include <kestrel/packet.hpp>
#include <kestrel/stats.hpp>
#include <memory>
#include <thread>

namespace {

void SteadyClockRead(benchmark::State& s) {
  for (auto _ : s) benchmark::DoNotOptimize(kestrel::now_ns());
}
BENCHMARK(SteadyClockRead);

void ThreadCpuClockRead(benchmark::State& s) {
  timespec ts;
  for (auto _ : s) {
    clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
    benchmark::DoNotOptimize(ts);
  }
}
BENCHMARK(ThreadCpuClockRead);

void SharedPtrCopy(benchmark::State& s) {
  auto p = std::make_shared<int>(1);
  for (auto _ : s) {
    std::shared_ptr<int> q = p;
    benchmark::DoNotOptimize(q);
  }
}
BENCHMARK(SharedPtrCopy);

void HistogramRecord(benchmark::State& s) {
  kestrel::Histogram h;
  std::uint64_t v = 1234;
  for (auto _ : s) {
    h.record(v);
    v = v * 1103515245 + 12345;
    v &= 0xfffff;
    benchmark::ClobberMemory();
  }
  benchmark::DoNotOptimize(h.count());
}
BENCHMARK(HistogramRecord);

// operator new/delete and the malloc family all go through Kestrel's attribution hook; glibc's
// own entry points (__libc_malloc/__libc_free) do not. Outside a node (here) the hook writes
// the block's 16-byte header only; inside one it also adds to the node's counters (an atomic
// add and three plain stores for an allocation, a compare-and-swap for a free).
void NewDeleteWithHook(benchmark::State& s) {
  for (auto _ : s) {
    void* p = ::operator new(64);
    benchmark::DoNotOptimize(p);
    ::operator delete(p);
  }
}
BENCHMARK(NewDeleteWithHook);

void MallocFree(benchmark::State& s) {
  for (auto _ : s) {
    void* p = std::malloc(64);
    benchmark::DoNotOptimize(p);
    std::free(p);
  }
}
BENCHMARK(MallocFree);

void PosixMemalign64Free(benchmark::State& s) {  // cv::fastMalloc's way
  for (auto _ : s) {
    void* p = nullptr;
    if (posix_memalign(&p, 64, 64) != 0) s.SkipWithError("posix_memalign failed");
    benchmark::DoNotOptimize(p);
    std::free(p);
  }
}
BENCHMARK(PosixMemalign64Free);

extern "C" void* __libc_malloc(std::size_t);
extern "C" void __libc_free(void*);
void LibcMallocFreeNoHook(benchmark::State& s) {
  for (auto _ : s) {
    void* p = __libc_malloc(64);
    benchmark::DoNotOptimize(p);
    __libc_free(p);
  }
}
BENCHMARK(LibcMallocFreeNoHook);

// A spinning handoff between two threads: one round trip per iteration.
void SpinPingPong(benchmark::State& s) {
  std::atomic<std::uint64_t> ping{0}, pong{0};
  std::atomic<bool> done{false};
  std::thread t([&] {
    std::uint64_t seen = 0;
    while (!done.load(std::memory_order_relaxed)) {
      std::uint64_t v = ping.load(std::memory_order_acquire);
      if (v != seen) {
        seen = v;
        pong.store(v, std::memory_order_release);
      }
    }
  });
  std::uint64_t i = 0;
  for (auto _ : s) {
    ping.store(++i, std::memory_order_release);
    while (pong.load(std::memory_order_acquire) != i) {
    }
  }
  done = true;
  t.join();
}
BENCHMARK(SpinPingPong)->UseRealTime();

// A futex handoff (std::atomic wait/notify): one round trip per iteration.
void FutexPingPong(benchmark::State& s) {
  std::atomic<std::uint32_t> ping{0}, pong{0};
  std::atomic<bool> done{false};
  std::thread t([&] {
    std::uint32_t seen = 0;
    for (;;) {
      ping.wait(seen);
      seen = ping.load();
      if (done.load()) break;
      pong.store(seen);
      pong.notify_one();
    }
  });
  std::uint32_t i = 0;
  for (auto _ : s) {
    ping.store(++i);
    ping.notify_one();
    std::uint32_t v;
    while ((v = pong.load()) != i) pong.wait(v);
  }
  done = true;
  ping.store(++i);
  ping.notify_one();
  t.join();
}
BENCHMARK(FutexPingPong)->UseRealTime();

}  // namespace
