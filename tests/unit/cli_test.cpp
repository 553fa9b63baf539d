// The `kestrel` runner end to end: exit codes, messages, summary, signals, schema.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <csignal>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <kestrel/error.hpp>
#include <kestrel/report.hpp>
#include <nlohmann/json.hpp>
#include <regex>
#include <sstream>
#include <thread>

#include "test_util.hpp"

using kestrel::test::run_command;
using testing::HasSubstr;

namespace {

const std::string kRunner = KESTREL_RUNNER;
const std::string kGraphs = std::string(KESTREL_SOURCE_DIR) + "/tests/graphs/";

kestrel::test::Command kestrel_cmd(const std::string& args) {
  return run_command(kRunner + " " + args);
}

// `kestrel plugins` over every type (a listing, or a typo matched against every name). Under
// the sanitizers LeakSanitizer's stop-the-world tracer crashes at its exit ("Tracer caught
// signal 11", as in google/sanitizers#1353) once all the plugins are loaded and described
// (with any one plugin fewer it passes), so there these run without the leak check; every
// other runner test loads the same plugins with it.
kestrel::test::Command list_all(const std::string& args) {
#ifdef KESTREL_SANITIZED
  return run_command("ASAN_OPTIONS=detect_leaks=0:abort_on_error=1 " + kRunner + " " + args);
#else
  return kestrel_cmd(args);
#endif
}

TEST(Cli, ValidateAcceptsGoodGraphs) {
  auto c = kestrel_cmd("validate " + kGraphs + "chain.json " + kGraphs + "loop.json " + kGraphs +
                       "endless.json " + kGraphs + "throwing.json");
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_THAT(c.out, HasSubstr("chain.json: ok (4 nodes)"));
  EXPECT_THAT(c.out, HasSubstr("loop.json: ok (3 nodes)"));
}

struct BadGraph {
  const char* file;
  const char* message;
};

TEST(Cli, ValidateRejectsBadGraphsWithWhereAndWhat) {
  const BadGraph cases[] = {
      {"malformed.json",
       "invalid/malformed.json:3:23: malformed JSON: syntax error while parsing object"},
      {"unknown_type.json",
       "invalid/unknown_type.json:3:27: /nodes/0/type: unknown node type 'test_countr' (did you "
       "mean 'test_counter'?)"},
      {"bad_param.json",
       "invalid/bad_param.json:3:63: /nodes/0/params/width: expected an integer in [1, 8192], got "
       "0 (node 'src', type 'test_counter')"},
      {"cycle.json", "cycle without a back edge: a -> b -> a"},
      {"type_mismatch.json",
       "/nodes/1/inputs/image: port type mismatch: 'src.value' emits 'test.value' but 'p.image' "
       "takes 'image'"},
      {"unknown_key.json",
       "/nodes/0/parameters: unknown node key 'parameters' (did you mean 'params'?)"},
  };
  for (const auto& bad : cases) {
    auto c = kestrel_cmd("validate " + kGraphs + "invalid/" + bad.file);
    EXPECT_EQ(c.status, 2) << bad.file << "\n" << c.out;
    EXPECT_THAT(c.out, HasSubstr(bad.message)) << bad.file;
  }
}

TEST(Cli, RunPrintsSummaryAndHonoursSet) {
  auto c = kestrel_cmd("run " + kGraphs + "chain.json --set src.count=7 --log-level warn");
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_TRUE(std::regex_search(c.out, std::regex(R"(\nout\s+test_sink\s+7\s+0\s+0\s+0\s)")))
      << c.out;
  EXPECT_TRUE(std::regex_search(c.out, std::regex(R"(\nsrc\s+test_counter\s+8\s+7\s)"))) << c.out;
  EXPECT_THAT(c.out, HasSubstr("executor sequential"));
}

TEST(Cli, RunWithOtherExecutorAndFrameLimit) {
  auto c = kestrel_cmd("run " + kGraphs +
                       "endless.json --executor sequential --frames 25 --set src.width=8");
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_TRUE(std::regex_search(c.out, std::regex(R"(\nout\s+test_sink\s+25\s)"))) << c.out;
}

TEST(Cli, FailingNodeExitsOneNamingIt) {
  auto c = kestrel_cmd("run " + kGraphs + "throwing.json");
  EXPECT_EQ(c.status, 1) << c.out;
  EXPECT_THAT(c.out, HasSubstr("kestrel: run failed: node 'boom' (type 'test_throw') failed in "
                               "process at seq 2: lens cap on"));
  auto skip =
      kestrel_cmd("run " + kGraphs + "throwing.json --log-level error --set boom.every=1000");
  EXPECT_EQ(skip.status, 0) << skip.out;
}

std::string slurp(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), {});
}

// A scratch folder of this process (another build's cli_test may run beside this one),
// removed when the test ends.
struct Scratch {
  explicit Scratch(const std::string& name)
      : dir(kestrel::test::scratch_dir(name)) {}
  ~Scratch() {
    std::error_code ec;
    std::filesystem::remove_all(dir, ec);
  }
  std::filesystem::path dir;
};

// How long a test waits for a runner to print a line or to exit before it fails (a hang fails
// the test in this time, not at ctest's limit). Generous: a loaded machine under ASan is slow.
constexpr auto kPatience = std::chrono::seconds(60);

// A runner started in the background by a shell, as a script does with `kestrel run g.json &`:
// the shell starts it with SIGINT ignored (POSIX, for asynchronous commands without job
// control), which is how SigintStopsCleanlyAndStillReports once hung for 20 minutes. Its
// stdout and stderr go to files in `dir`, which the test polls for the lines it waits for.
class BackgroundRun {
 public:
  BackgroundRun(const std::filesystem::path& dir, const std::string& args) : dir_(dir) {
    std::string script = "cd '" + dir.string() + "' || exit 1; " + kRunner + " " + args +
                         " >out.txt 2>err.txt & echo $! >pid.txt; wait $!; echo $? >rc.txt";
    shell_ = fork();
    if (shell_ == 0) {
      setpgid(0, 0);  // a group of its own, which the destructor can end whatever happened
      execl("/bin/sh", "sh", "-c", script.c_str(), static_cast<char*>(nullptr));
      _exit(127);
    }
  }
  ~BackgroundRun() {
    if (shell_ <= 0) return;
    if (!exited_) kill(-shell_, SIGKILL);  // the shell and the runner, if a test failed early
    waitpid(shell_, nullptr, 0);
  }
  // Polls the runner's stderr (its log) until it holds `text`; false after kPatience.
  bool wait_for_log(const std::string& text) {
    return poll([&] { return slurp(dir_ / "err.txt").find(text) != std::string::npos; });
  }
  // Polls until `name` exists in the run's directory; false after kPatience.
  bool wait_for_file(const std::string& name) {
    return poll([&] { return std::filesystem::exists(dir_ / name); });
  }
  void signal(int sig) {
    const pid_t p = pid();
    ASSERT_GT(p, 0) << "the shell wrote no pid";  // kill(-1) would signal every process
    ASSERT_EQ(kill(p, sig), 0);
  }
  // The runner's process id, once the shell has written it; -1 if it never does.
  pid_t pid() {
    if (pid_ <= 0 && poll([&] { return slurp(dir_ / "pid.txt").find('\n') != std::string::npos; }))
      pid_ = std::stoi(slurp(dir_ / "pid.txt"));
    return pid_;
  }
  // The runner's exit status once it has exited; -1 (and the runner killed) after kPatience.
  int status() {
    exited_ = poll([&] { return slurp(dir_ / "rc.txt").find('\n') != std::string::npos; });
    if (!exited_) return -1;
    return std::stoi(slurp(dir_ / "rc.txt"));
  }
  std::string out() const { return slurp(dir_ / "out.txt"); }
  std::string err() const { return slurp(dir_ / "err.txt"); }

 private:
  template <class F>
  static bool poll(F done) {
    auto until = std::chrono::steady_clock::now() + kPatience;
    while (!done()) {
      if (std::chrono::steady_clock::now() > until) return false;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    return true;
  }
  std::filesystem::path dir_;
  pid_t shell_ = -1, pid_ = -1;
  bool exited_ = false;
};

// The condition the runner must survive: a background job of `sh -c` has SIGINT ignored.
TEST(Cli, BackgroundJobsOfAShellStartWithSigintIgnored) {
  auto c = run_command("sh -c 'grep SigIgn /proc/self/status & wait'");
  std::smatch m;
  ASSERT_TRUE(std::regex_search(c.out, m, std::regex(R"(SigIgn:\s+([0-9a-f]+))"))) << c.out;
  EXPECT_TRUE(std::stoull(m[1], nullptr, 16) & (1ull << (SIGINT - 1))) << c.out;
}

TEST(Cli, SigintStopsCleanlyAndStillReports) {
  Scratch scratch("cli_sigint");
  const auto& dir = scratch.dir;
  BackgroundRun run(dir, "run " + kGraphs + "endless.json --report run.json");
  ASSERT_TRUE(run.wait_for_log("running 3 nodes with the pipelined executor")) << run.err();
  run.signal(SIGINT);
  ASSERT_EQ(run.status(), 0) << run.err() << run.out();
  EXPECT_THAT(run.err(), HasSubstr("SIGINT received: stopping sources and draining"));
  EXPECT_THAT(run.out(), HasSubstr("stopped by signal"));
  std::smatch m;
  std::string out = run.out();
  ASSERT_TRUE(std::regex_search(out, m, std::regex(R"(\nsrc\s+test_counter\s+\d+\s+(\d+)\s)")))
      << out;
  std::uint64_t emitted = std::stoull(m[1]);
  ASSERT_TRUE(std::regex_search(out, m, std::regex(R"(\nout\s+test_sink\s+(\d+)\s+\d+\s+0\s)")))
      << out;
  EXPECT_EQ(std::stoull(m[1]), emitted);  // drained: every packet reached the sink
  auto report = nlohmann::json::parse(slurp(dir / "run.json"));
  EXPECT_EQ(report["process"]["stopped"], true);
}

// The thread that takes the stop signals sleeps until one comes: no periodic wake-up on a
// small board's idle core (it once woke every 100 ms). Its context switches over half a
// second of a run are counted from /proc; the destructor's own signal then ends it (a run that
// did not end would fail status()).
TEST(Cli, TheSignalThreadSleepsUntilASignalComes) {
  Scratch scratch("cli_signal_thread");
  const auto& dir = scratch.dir;
  BackgroundRun run(dir, "run " + kGraphs + "endless.json");
  ASSERT_TRUE(run.wait_for_log("running 3 nodes with the pipelined executor")) << run.err();
  ASSERT_GT(run.pid(), 0);
  const std::string task = "/proc/" + std::to_string(run.pid()) + "/task/";
  std::filesystem::path watcher;
  for (const auto& t : std::filesystem::directory_iterator(task)) {
    if (slurp(t.path() / "comm") == "kestrel-signals\n") watcher = t.path();
  }
  ASSERT_FALSE(watcher.empty()) << "no thread named kestrel-signals in " << task;
  auto switches = [&] {
    std::smatch m;
    const std::string status = slurp(watcher / "status");
    EXPECT_TRUE(std::regex_search(status, m, std::regex(R"(voluntary_ctxt_switches:\s+(\d+))")))
        << status;
    return m.empty() ? 0ull : std::stoull(m[1]);
  };
  const auto before = switches();
  // Half a second measured: a thread that woke every 100 ms to look would switch 5 times.
  // One is allowed: the thread's first sleep, had it not begun when `before` was read.
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_LE(switches(), before + 1);
  run.signal(SIGINT);
  ASSERT_EQ(run.status(), 0) << run.err() << run.out();
  EXPECT_THAT(run.err(), HasSubstr("SIGINT received: stopping sources and draining"));
}

// KESTREL_OPENCV_PARALLEL=opencv keeps OpenCV's own parallel_for_ backend, and says so; by
// default Kestrel's runs the regions (and the same graph gives the same frames either way).
TEST(Cli, OpencvParallelBackendCanBeKeptByEnvironment) {
  Scratch scratch("cli_cv_backend");
  const auto& dir = scratch.dir;
  std::ofstream(dir / "g.json") << R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 20, "width": 4, "height": 4}},
    {"id": "n", "type": "test_slow", "inputs": {"image": "src.image"},
     "params": {"micros": 800, "mode": "parallel", "stripes": 8}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "n.image"}}]})";
  const std::string graph = (dir / "g.json").string();
  auto own = run_command("KESTREL_OPENCV_PARALLEL=opencv " + kRunner + " run " + graph);
  EXPECT_EQ(own.status, 0) << own.out;
  EXPECT_THAT(own.out, HasSubstr("OpenCV's own parallel_for_ backend runs"));
  EXPECT_TRUE(std::regex_search(own.out, std::regex(R"(\nout\s+test_sink\s+20\s)"))) << own.out;
  auto ours = kestrel_cmd("run " + graph);
  EXPECT_EQ(ours.status, 0) << ours.out;
  EXPECT_THAT(ours.out, testing::Not(HasSubstr("OpenCV's own parallel_for_ backend")));
  EXPECT_TRUE(std::regex_search(ours.out, std::regex(R"(\nout\s+test_sink\s+20\s)"))) << ours.out;
}

// The signals are the runner's from the first line of main: one that comes while the graph
// loads (here a node's configure takes 10 s) ends the runner at once, where it used to be
// discarded (SIGINT ignored by the shell, not yet blocked) and the run then went on forever.
TEST(Cli, SignalWhileTheGraphLoadsEndsTheRunnerAtOnce) {
  Scratch scratch("cli_sigint_loading");
  const auto& dir = scratch.dir;
  std::ofstream(dir / "g.json") << R"({"nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 0}},
    {"id": "slow", "type": "test_slow", "inputs": {"image": "src.image"},
     "params": {"micros": 0, "configure_ms": 10000}}]})";
  BackgroundRun run(dir, "run g.json");
  ASSERT_TRUE(run.wait_for_log("test_slow: configuring")) << run.err();
  run.signal(SIGINT);
  ASSERT_EQ(run.status(), 130) << run.err() << run.out();
  EXPECT_THAT(run.err(), HasSubstr("SIGINT received before the run started: exiting"));
  EXPECT_EQ(run.out(), "");  // nothing ran
}

// With --metrics the server's threads start after the signals are the runner's: SIGTERM
// still drains, prints the summary, writes the report and finishes the video.
TEST(Cli, SigtermWithMetricsStillDrainsAndFinishesTheVideo) {
  Scratch scratch("cli_sigterm_metrics");
  const auto& dir = scratch.dir;
  std::ofstream(dir / "g.json") << R"({"executor": {"kind": "pipelined", "max_fps": 200},
    "nodes": [
      {"id": "cam", "type": "test_pattern", "params": {"width": 64, "height": 48}},
      {"id": "rec", "type": "video_writer", "inputs": {"image": "cam.image"},
       "params": {"file": "v.avi", "fps": 25}}]})";
  BackgroundRun run(dir, "run g.json --metrics 127.0.0.1:0 --report run.json");
  ASSERT_TRUE(run.wait_for_log("running 2 nodes with the pipelined executor")) << run.err();
  EXPECT_THAT(run.err(), HasSubstr("metrics at http://127.0.0.1:"));
  // The writer opens its part file with the first frame: a SIGTERM before that (a loaded
  // machine once sent it there) leaves no video to finish.
  ASSERT_TRUE(run.wait_for_file(".v.part.avi")) << run.err();
  run.signal(SIGTERM);
  ASSERT_EQ(run.status(), 0) << run.err() << run.out();
  EXPECT_THAT(run.err(), HasSubstr("SIGTERM received: stopping sources and draining"));
  EXPECT_THAT(run.out(), HasSubstr("stopped by signal"));
  EXPECT_TRUE(nlohmann::json::parse(slurp(dir / "run.json"))["process"]["stopped"]);
  EXPECT_GT(std::filesystem::file_size(dir / "v.avi"), 0u);
  for (const auto& f : std::filesystem::directory_iterator(dir))
    EXPECT_EQ(f.path().filename().string().find(".part"), std::string::npos) << f.path();
}

// A second SIGINT while a slow node drains a full queue: stop at once. The queue is dropped
// (counted), every node is still stopped, the summary and report are still written, exit 130.
TEST(Cli, SecondSigintStopsAtOnceAndStillReports) {
  Scratch scratch("cli_second_sigint");
  const auto& dir = scratch.dir;
  std::ofstream(dir / "g.json") << R"({"executor": {"kind": "pipelined"}, "nodes": [
    {"id": "src", "type": "test_counter", "params": {"count": 0, "width": 8, "height": 8}},
    {"id": "slow", "type": "test_slow", "params": {"micros": 50000},
     "inputs": {"image": {"from": "src.image", "queue": 64}}},
    {"id": "out", "type": "test_sink", "inputs": {"image": "slow.image"},
     "params": {"log": "seqs.txt"}}]})";
  BackgroundRun run(dir, "run g.json --report run.json --stats-interval 0.1");
  ASSERT_TRUE(run.wait_for_log("running 3 nodes with the pipelined executor")) << run.err();
  // The first stats line: the run has gone on for 0.1 s, in which the unpaced source has
  // filled the queue (on a loaded machine the first SIGINT once came before it had, the
  // drain took one frame and the run ended with 0 before the second signal).
  ASSERT_TRUE(run.wait_for_log("] t=0.")) << run.err();
  run.signal(SIGINT);
  ASSERT_TRUE(run.wait_for_log("stopping sources and draining")) << run.err();
  run.signal(SIGINT);  // draining 64 packets would take 3.2 s
  ASSERT_EQ(run.status(), 130) << run.err() << run.out();
  EXPECT_THAT(run.err(), HasSubstr("SIGINT received again: stopping at once"));
  EXPECT_THAT(run.out(), HasSubstr("stopped at once by signal"));
  auto report = nlohmann::json::parse(slurp(dir / "run.json"));
  EXPECT_GT(report["nodes"]["slow"]["inputs"]["image"]["dropped"].get<int>(), 0);
  EXPECT_TRUE(std::filesystem::exists(dir / "seqs.txt"));  // out was stopped
}

TEST(Cli, OutputPathsAreCheckedBeforeAnythingRuns) {
  Scratch scratch("cli_outputs_checked");
  const auto& dir = scratch.dir;
  std::ofstream(dir / "file") << "a file, not a folder";
  std::string sink_log = (dir / "seqs.txt").string();
  auto c = kestrel_cmd("run " + kGraphs + "chain.json --set out.log=" + sink_log + " --trace " +
                       (dir / "t.json").string() + " --report " + (dir / "file/run.json").string());
  EXPECT_EQ(c.status, 2) << c.out;
  EXPECT_THAT(c.out, HasSubstr("kestrel: --report: cannot write '" +
                               (dir / "file/run.json").string() + "': cannot create folder '" +
                               (dir / "file").string() + "': Not a directory"));
  EXPECT_THAT(c.out, testing::Not(HasSubstr("executor sequential")));  // no summary: no run
  EXPECT_FALSE(std::filesystem::exists(sink_log));
  EXPECT_FALSE(std::filesystem::exists(dir / "t.json"));
  c = kestrel_cmd("run " + kGraphs + "chain.json --report " + dir.string());
  EXPECT_EQ(c.status, 2) << c.out;
  EXPECT_THAT(c.out, HasSubstr("--report: cannot write '" + dir.string() + "': it is a folder"));
  c = kestrel_cmd("run " + kGraphs + "chain.json --report x.json --html ./x.json");
  EXPECT_EQ(c.status, 2) << c.out;
  EXPECT_THAT(c.out, HasSubstr("--html: cannot write './x.json': also named by --report"));
  // Folders are made as needed.
  c = kestrel_cmd("run " + kGraphs + "chain.json --log-level warn --report " +
                  (dir / "a/b/run.json").string() + " --trace " + (dir / "c/t.json").string());
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_EQ(nlohmann::json::parse(slurp(dir / "a/b/run.json"))["nodes"]["out"]["calls"], 50);
  EXPECT_TRUE(nlohmann::json::parse(slurp(dir / "c/t.json")).contains("traceEvents"));
  std::vector<std::string> left;
  for (const auto& f : std::filesystem::recursive_directory_iterator(dir))
    left.push_back(f.path().filename().string());
  std::sort(left.begin(), left.end());
  EXPECT_EQ(left, (std::vector<std::string>{"a", "b", "c", "file", "run.json", "t.json"}));
}

// The report says whose heap thresholds the process ran with: libkestrel's, or the user's
// where the environment sets one. Variables that are not thresholds leave them libkestrel's.
TEST(Cli, TheReportSaysWhoseHeapThresholdsTheRunHad) {
  Scratch scratch("cli_heap");
  const auto report = scratch.dir / "run.json";
  // Without the variables the test's own environment may have.
  const std::string run =
      "env -u GLIBC_TUNABLES -u MALLOC_TRIM_THRESHOLD_ "
      "-u MALLOC_MMAP_THRESHOLD_ ";
  const std::string args = " " + kRunner + " run " + kGraphs + "chain.json --log-level warn " +
                           "--report " + report.string();
  struct Case {
    const char* env;
    bool users;
  };
  for (const Case& c : {Case{"", false}, Case{"MALLOC_TOP_PAD_=65536", false},
                        Case{"GLIBC_TUNABLES=glibc.malloc.trim_threshold=131072", true},
                        Case{"MALLOC_MMAP_THRESHOLD_=65536", true}}) {
    std::filesystem::remove(report);
    auto out = run_command(run + c.env + args);
    ASSERT_EQ(out.status, 0) << c.env << "\n" << out.out;
    const auto heap = nlohmann::json::parse(slurp(report))["process"]["heap"];
#ifdef KESTREL_SANITIZED
    EXPECT_EQ(heap["policy"], "sanitizer") << c.env;
#else
    EXPECT_EQ(heap["policy"], c.users ? "environment" : "kestrel") << c.env;
    EXPECT_EQ(heap["trim_threshold_bytes"], c.users ? 0 : 64 << 20) << c.env;
    EXPECT_EQ(heap["mmap_threshold_bytes"], c.users ? 0 : 32 << 20) << c.env;
#endif
  }
}

// An output that cannot be written when the run ends (here its folder became a file) is
// reported, exit 1, and the other outputs are written all the same.
TEST(Cli, OneOutputFailingAfterTheRunDoesNotStopTheOthers) {
  Scratch scratch("cli_outputs_after");
  const auto& dir = scratch.dir;
  BackgroundRun run(dir, "run " + kGraphs +
                             "endless.json --report r/run.json --trace t/trace.json "
                             "--html h/run.html");
  ASSERT_TRUE(run.wait_for_log("running 3 nodes")) << run.err();
  std::filesystem::remove_all(dir / "r");
  std::ofstream(dir / "r") << "in the way";
  run.signal(SIGINT);
  ASSERT_EQ(run.status(), 1) << run.err() << run.out();
  EXPECT_THAT(run.err(),
              HasSubstr("kestrel: --report: cannot write 'r/run.json': Not a directory"));
  EXPECT_THAT(run.out(), HasSubstr("stopped by signal"));
  EXPECT_TRUE(nlohmann::json::parse(slurp(dir / "t/trace.json")).contains("traceEvents"));
  EXPECT_THAT(slurp(dir / "h/run.html"), HasSubstr("<html"));
}

TEST(Cli, StatsIntervalIsRangeChecked) {
  for (const char* bad : {"1e-9", "0.01", "3601", "-1", "nan", "inf", "5s"}) {
    auto c = kestrel_cmd("run " + kGraphs + "chain.json --stats-interval " + bad);
    EXPECT_EQ(c.status, 2) << bad;
    EXPECT_THAT(c.out, HasSubstr(std::string("--stats-interval expects 0 (no samples) or seconds "
                                             "in [0.05, 3600], got '") +
                                 bad + "'"));
  }
  for (const char* good : {"0", "0.0", "0.05", "3600"}) {
    auto c = kestrel_cmd("run " + kGraphs + "chain.json --log-level warn --stats-interval " + good);
    EXPECT_EQ(c.status, 0) << good << "\n" << c.out;
  }
  auto c = kestrel_cmd("run " + kGraphs + "chain.json --duration inf");
  EXPECT_EQ(c.status, 2);
  EXPECT_THAT(c.out, HasSubstr("--duration expects a positive number of seconds (at most 1e9), "
                               "got 'inf'"));
}

// write_file: the target is the old file or the new one, never part of one; errors name the
// path and the reason.
TEST(WriteFile, AFailedWriteLeavesTheOldFileAndNoTemporary) {
  GTEST_FLAG_SET(death_test_style, "fast");  // the child writes where this process looks
  Scratch scratch("write_file_fails");
  const auto& dir = scratch.dir;
  auto target = dir / "run.json";
  kestrel::write_file(target, "old\n");
  ASSERT_EQ(slurp(target), "old\n");
  // A file-size limit makes the write fail part-way (EFBIG, SIGXFSZ ignored), as a full disk
  // does; in a child process, which keeps the limit to itself.
  auto write_past_the_limit = [&] {
    std::signal(SIGXFSZ, SIG_IGN);
    rlimit lim{4096, 4096};
    setrlimit(RLIMIT_FSIZE, &lim);
    try {
      kestrel::write_file(target, std::string(1 << 20, 'x'));
    } catch (const kestrel::Error& e) {
      std::fprintf(stderr, "%s\n", e.what());
      std::exit(0);
    }
    std::exit(1);
  };
  EXPECT_EXIT(write_past_the_limit(), testing::ExitedWithCode(0),
              "cannot write '.*run.json': File too large");
  EXPECT_EQ(slurp(target), "old\n");
  std::vector<std::string> left;
  for (const auto& f : std::filesystem::directory_iterator(dir))
    left.push_back(f.path().filename().string());
  EXPECT_EQ(left, std::vector<std::string>{"run.json"});
}

TEST(WriteFile, ErrorsNameThePathAndTheReason) {
  Scratch scratch("write_file_errors");
  const auto& dir = scratch.dir;
  auto message = [](const std::filesystem::path& p) {
    try {
      kestrel::write_file(p, "x");
    } catch (const kestrel::Error& e) {
      EXPECT_EQ(e.code(), kestrel::ErrorCode::kIo);
      return std::string(e.what());
    }
    return std::string("no error");
  };
  EXPECT_EQ(
      message(dir / "no/such/run.json"),
      "cannot write '" + (dir / "no/such/run.json").string() + "': No such file or directory");
  std::filesystem::create_directory(dir / "sub");
  EXPECT_EQ(message(dir / "sub"), "cannot write '" + (dir / "sub").string() + "': Is a directory");
  std::vector<std::string> left;
  for (const auto& f : std::filesystem::directory_iterator(dir))
    left.push_back(f.path().filename().string());
  EXPECT_EQ(left, std::vector<std::string>{"sub"});  // no temporary file left behind
  kestrel::write_file(dir / "ok.txt", "new\n");
  EXPECT_EQ(slurp(dir / "ok.txt"), "new\n");
}

TEST(Cli, UsageErrorsExitTwo) {
  EXPECT_EQ(kestrel_cmd("").status, 2);
  auto c = kestrel_cmd("frobnicate");
  EXPECT_EQ(c.status, 2);
  EXPECT_THAT(c.out, HasSubstr("kestrel: unknown command 'frobnicate'"));
  c = kestrel_cmd("run " + kGraphs + "chain.json --fast");
  EXPECT_EQ(c.status, 2);
  EXPECT_THAT(c.out, HasSubstr("unknown option '--fast'"));
  c = kestrel_cmd("run " + kGraphs + "chain.json --frames ten");
  EXPECT_THAT(c.out, HasSubstr("--frames expects a non-negative integer, got 'ten'"));
  c = kestrel_cmd("run " + kGraphs + "chain.json --plugin-path /nonexistent/dir");
  EXPECT_EQ(c.status, 2);
  EXPECT_THAT(c.out,
              HasSubstr("plugin directory '/nonexistent/dir' (from --plugin-path) does not exist"));
  c = kestrel_cmd("run /nonexistent/g.json");
  EXPECT_EQ(c.status, 2);
  EXPECT_THAT(c.out, HasSubstr("/nonexistent/g.json: cannot read graph file (no such file)"));
}

TEST(Cli, HelpOnEveryVerb) {
  for (const char* verb : {"run", "validate", "plugins", "schema", "dot"}) {
    auto c = kestrel_cmd(std::string(verb) + " --help");
    EXPECT_EQ(c.status, 0) << verb;
    EXPECT_THAT(c.out, HasSubstr(std::string("usage: kestrel ") + verb)) << verb;
  }
  auto c = kestrel_cmd("help");
  EXPECT_EQ(c.status, 0);
  EXPECT_THAT(c.out, HasSubstr("Exit status: 0 ok, 1 the run failed"));
}

TEST(Cli, DotDrawsTheWiredGraph) {
  auto c = kestrel_cmd("dot " + kGraphs + "loop.json");
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_THAT(c.out, HasSubstr("\"src\" -> \"inc\" [label=\"value -> value (test.value)\"];"));
  EXPECT_THAT(
      c.out,
      HasSubstr("\"inc\" -> \"src\" [label=\"value -> feedback (test.value)\", style=dashed"));
}

TEST(Cli, PluginsListsContracts) {
  auto c = list_all("plugins --json");
  ASSERT_EQ(c.status, 0) << c.out;
  auto all = nlohmann::json::parse(c.out);
  auto it = std::find_if(all.begin(), all.end(), [](auto& t) { return t["name"] == "test_scale"; });
  ASSERT_NE(it, all.end());
  EXPECT_EQ((*it)["plugin"], "kestrel_testnodes");
  EXPECT_EQ((*it)["inputs"][0]["type"], "test.value");
  EXPECT_EQ((*it)["params"][0]["name"], "factor");
  EXPECT_EQ((*it)["params"][0]["type"], "number");
  EXPECT_EQ((*it)["params"][0]["max"], 1000);
  EXPECT_EQ((*it)["params"][2]["choices"], nlohmann::json({"round", "floor"}));
  EXPECT_EQ((*it)["params"][0]["live"], true);
  EXPECT_FALSE((*it)["params"][2].contains("live"));
  EXPECT_EQ((*it)["rules"], nlohmann::json({"min <= max"}));
  auto pass = std::find_if(all.begin(), all.end(), [](auto& t) { return t["name"] == "test_pass"; });
  ASSERT_NE(pass, all.end());
  EXPECT_EQ((*pass)["outputs"][0]["follows"], "image");
  auto counter =
      std::find_if(all.begin(), all.end(), [](auto& t) { return t["name"] == "test_counter"; });
  ASSERT_NE(counter, all.end());
  EXPECT_EQ((*counter)["outputs"][0]["encodings"], nlohmann::json({"bgr8"}));
  EXPECT_EQ((*counter)["outputs"][0]["size"], "from params");
  auto text = kestrel_cmd("plugins test_scale");
  EXPECT_THAT(text.out, HasSubstr("param factor       number = 1.0 in [-1000.0, 1000.0] live"));
  EXPECT_THAT(text.out, HasSubstr("rule  min <= max"));
  EXPECT_THAT(kestrel_cmd("plugins test_counter").out,
              HasSubstr("out image        image        [bgr8; size from params] one frame"));
}

// The plain listing is one line per node type (a plugin's long doc does not flood it); named
// types are shown in full; an unknown name is a usage error with a suggestion.
TEST(Cli, PluginsListsOneLinePerTypeAndNamedTypesInFull) {
  auto list = list_all("plugins");
  ASSERT_EQ(list.status, 0) << list.out;
  auto line_of = [&](const std::string& type) {
    std::istringstream in(list.out);
    for (std::string line; std::getline(in, line);) {
      if (line.rfind(type + " ", 0) == 0) return line;
    }
    return std::string();
  };
  EXPECT_THAT(line_of("test_pattern"), testing::MatchesRegex("test_pattern +kestrel_sources .+"));
  EXPECT_THAT(line_of("ccd"), testing::MatchesRegex("ccd +kestrel_preprocessors .+"));
  EXPECT_THAT(list.out, testing::Not(HasSubstr("param ")));
  auto all = nlohmann::json::parse(list_all("plugins --json").out);
  EXPECT_THAT(list.out, HasSubstr(std::to_string(all.size()) + " node types; "));
  std::size_t lines = std::count(list.out.begin(), list.out.end(), '\n');
  EXPECT_EQ(lines, all.size() + 2);  // the types, a blank line, the hint

  auto one = kestrel_cmd("plugins test_pattern");
  ASSERT_EQ(one.status, 0) << one.out;
  EXPECT_THAT(one.out, HasSubstr("test_pattern  (plugin kestrel_sources"));
  EXPECT_THAT(one.out, HasSubstr("  out image"));
  EXPECT_THAT(one.out, testing::Not(HasSubstr("ccd  (plugin")));

  auto typo = list_all("plugins test_patern");
  EXPECT_EQ(typo.status, 2);
  EXPECT_THAT(typo.out, HasSubstr("no node type 'test_patern' (did you mean 'test_pattern'?)"));
}

TEST(Cli, CommittedSchemaIsWhatTheRunnerGenerates) {
  auto c = kestrel_cmd("schema");
  ASSERT_EQ(c.status, 0) << c.out;
  std::ifstream in(std::string(KESTREL_SOURCE_DIR) + "/schemas/graph.schema.json");
  ASSERT_TRUE(in) << "schemas/graph.schema.json is missing";
  std::string committed((std::istreambuf_iterator<char>(in)), {});
  EXPECT_EQ(nlohmann::json::parse(c.out), nlohmann::json::parse(committed))
      << "regenerate it: build/bin/kestrel schema > schemas/graph.schema.json";
}

}  // namespace
