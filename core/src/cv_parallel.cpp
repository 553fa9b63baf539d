// OpenCV's parallel_for_ backend (cv::parallel::ParallelForAPI, OpenCV >= 4.5.2).
//
// OpenCV runs at most one parallel region at a time in a process (a nested or concurrent
// parallel_for_ runs its body serially on its caller: core/src/parallel.cpp, its
// flagNestedParallelFor), so one region is in flight here at a time; a region that still finds
// one in flight runs serially too. A region's stripes are taken one by one from an atomic
// counter by its caller and by the workers that joined it. A worker joins under the lock only
// while the region is open; the caller, once no stripe is left, closes it and waits for the
// workers that joined, never for one that is still waking, so a region costs its caller no
// more than its stripes and one wake-up call.
//
// The backend is never destroyed (a reference is kept on purpose): at exit, static
// destruction would otherwise join workers under a region still running on another thread.
// In a child of fork() the workers do not exist; every region there runs on its caller.
#include "cv_parallel.hpp"

#include <pthread.h>
#include <spdlog/spdlog.h>
#include <sys/prctl.h>
#include <time.h>

#include <opencv2/core/parallel/parallel_backend.hpp>

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <cstdlib>
#include <exception>
#include <memory>
#include <mutex>
#include <string_view>
#include <thread>
#include <vector>

#include "memory.hpp"

namespace kestrel::detail {
namespace {

std::uint64_t thread_cpu_ns() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return std::uint64_t(ts.tv_sec) * 1'000'000'000u + std::uint64_t(ts.tv_nsec);
}

thread_local int t_thread_num = 0;  // 0: a region's caller or any other thread
thread_local bool t_in_region = false;  // a region's caller or worker, inside it
std::atomic<bool> g_forked{false};      // in a child of fork(): no workers

class AccountedParallelFor final : public cv::parallel::ParallelForAPI {
 public:
  void parallel_for(int tasks, FN_parallel_for_body_cb_t body, void* data) override {
    if (g_forked.load(std::memory_order_relaxed) || t_in_region) {
      body(0, tasks, data);
      return;
    }
    std::unique_lock region(region_mu_, std::try_to_lock);
    if (!region || threads_.load(std::memory_order_relaxed) <= 1 || tasks <= 1) {
      body(0, tasks, data);
      return;
    }
    Region r{body, data, tasks, mem::t_tag, {0}, 0, nullptr};
    {
      std::lock_guard lock(mu_);
      start_workers();
      region_ = &r;
      ++generation_;
    }
    wake_.notify_all();
    const bool shared = mem::t_shared;
    mem::t_shared = true;
    t_in_region = true;
    run_stripes(r);
    t_in_region = false;
    mem::t_shared = shared;
    {
      std::unique_lock lock(mu_);
      region_ = nullptr;  // no worker joins from here on
      done_.wait(lock, [&] { return r.joined == 0; });
    }
    // A cv::setNumThreads from inside the region (which must not wait for it) takes effect
    // now.
    if (int n = pending_threads_.exchange(0, std::memory_order_relaxed)) resize(n);
    if (r.error) std::rethrow_exception(r.error);
  }

  int getThreadNum() const override { return t_thread_num; }
  int getNumThreads() const override { return threads_.load(std::memory_order_relaxed); }
  int setNumThreads(int n) override {
    const int was = threads_.load(std::memory_order_relaxed);
    const int want = n > 0 ? n : 1;  // OpenCV: 0 runs every region serially
    if (t_in_region) {  // the region's end applies it
      pending_threads_.store(want, std::memory_order_relaxed);
      return was;
    }
    std::lock_guard region(region_mu_);  // not while a region runs
    resize(want);
    return was;
  }
  const char* getName() const override { return "kestrel"; }

 private:
  struct Region {
    FN_parallel_for_body_cb_t body;
    void* data;
    int tasks;
    std::uint32_t tag;
    std::atomic<int> next{0};
    int joined = 0;  // under mu_
    std::exception_ptr error;  // the first stripe that threw, under mu_
  };

  void run_stripes(Region& r) {
    for (int i = r.next.fetch_add(1, std::memory_order_relaxed); i < r.tasks;
         i = r.next.fetch_add(1, std::memory_order_relaxed)) {
      try {
        r.body(i, i + 1, r.data);
      } catch (...) {  // OpenCV's loop wrapper records its own; this is a last resort
        std::lock_guard lock(mu_);
        if (!r.error) r.error = std::current_exception();
      }
    }
  }

  // Under region_mu_.
  void resize(int threads) {
    if (threads == threads_.load(std::memory_order_relaxed)) return;
    stop_workers();
    threads_.store(threads, std::memory_order_relaxed);
  }

  // Under mu_. A worker that cannot be started (no threads left) leaves the region to the
  // others and the caller; its bookkeeping is nobody's allocation, not the calling node's.
  void start_workers() {
    if (started_) return;
    started_ = true;
    stop_ = false;
    mem::TagScope untagged(0);
    for (int k = 1; k < threads_.load(std::memory_order_relaxed); ++k) {
      try {
        workers_.emplace_back([this, k] { work(k); });
      } catch (const std::exception& e) {
        spdlog::warn("OpenCV's parallel regions run on {} threads, not {}: {}", k,
                     threads_.load(std::memory_order_relaxed), e.what());
        break;
      }
    }
  }

  void stop_workers() {
    {
      std::lock_guard lock(mu_);
      stop_ = true;
    }
    wake_.notify_all();
    for (auto& w : workers_) w.join();
    workers_.clear();
    started_ = false;
  }

  void work(int k) {
    prctl(PR_SET_NAME, "kestrel-cv", 0, 0, 0);
    t_thread_num = k;
    std::uint64_t seen = 0;
    std::unique_lock lock(mu_);
    for (;;) {
      wake_.wait(lock, [&] { return stop_ || (region_ && generation_ != seen); });
      if (stop_) return;
      seen = generation_;
      Region& r = *region_;
      ++r.joined;
      lock.unlock();
      const std::uint64_t cpu0 = thread_cpu_ns();
      mem::set_current(r.tag);
      mem::t_shared = true;
      t_in_region = true;
      run_stripes(r);
      t_in_region = false;
      mem::t_shared = false;
      mem::set_current(0);
      mem::add_helper_cpu(r.tag, thread_cpu_ns() - cpu0);
      lock.lock();
      if (--r.joined == 0) done_.notify_all();
    }
  }

  std::mutex region_mu_;  // one region at a time
  std::atomic<int> threads_{1};  // set by OpenCV on install (its default: the usable cores)
  std::atomic<int> pending_threads_{0};  // set inside a region, applied at its end
  std::mutex mu_;
  std::condition_variable wake_, done_;
  Region* region_ = nullptr;
  std::uint64_t generation_ = 0;
  bool stop_ = false, started_ = false;
  std::vector<std::thread> workers_;
};

std::shared_ptr<AccountedParallelFor>* g_backend = nullptr;  // kept to the end: see the top

}  // namespace

void install_cv_parallel() {
  static std::once_flag once;
  std::call_once(once, [] {
    const char* env = std::getenv("KESTREL_OPENCV_PARALLEL");
    if (env && std::string_view(env) == "opencv") {
      spdlog::info("KESTREL_OPENCV_PARALLEL=opencv: OpenCV's own parallel_for_ backend runs, and "
                   "what its threads do is counted to no node");
      return;
    }
    auto api = std::make_shared<AccountedParallelFor>();
    g_backend = new std::shared_ptr<AccountedParallelFor>(api);
    pthread_atfork(nullptr, nullptr, [] { g_forked.store(true, std::memory_order_relaxed); });
    cv::parallel::setParallelForBackend(api);
  });
}

}  // namespace kestrel::detail
