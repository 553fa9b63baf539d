// The DDS publisher's bounded batching (kestrel::dds::Linger): which writes it holds, by the
// mean gap it keeps (given times, so no clock is involved), that a hold is bounded on the
// writing thread, and that its own thread flushes once the writes stop and not while they go
// on (run under TSan with the executor tests).
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <cstdint>
#include <kestrel/dds/linger.hpp>
#include <thread>

namespace {

using kestrel::dds::Linger;
using Clock = Linger::Clock;
using std::chrono::microseconds;
using std::chrono::milliseconds;

// A period of an hour: the thread never fires within a test that gives the times itself.
constexpr auto kHour = std::chrono::hours(1);

TEST(DdsLinger, WritesFarApartAreFlushedEachAtOnce) {
  std::atomic<int> flushes{0};
  Linger linger(milliseconds(1), [&] { ++flushes; });
  Clock::time_point t = Clock::now();
  for (int i = 0; i < 50; ++i) {
    t += milliseconds(2);  // two periods apart: fewer than two in a period
    EXPECT_FALSE(linger.hold(t)) << "write " << i;
  }
  EXPECT_EQ(linger.flushes(), 0u);
  EXPECT_EQ(flushes.load(), 0);
}

TEST(DdsLinger, WritesCloseTogetherAreHeldOnceTheMeanGapFalls) {
  Linger linger(kHour, [] {});
  // The first write counts as the longest gap the mean takes (the period, here): each write
  // 10 µs after
  // the one before brings it down by an eighth of the difference, and a write is held once
  // the mean is under half the period: 7/8 to the 6th is 0.45, so from the seventh on.
  Clock::time_point t = Clock::now();
  int first_held = -1;
  for (int i = 0; i < 20; ++i) {
    t += microseconds(10);
    if (linger.hold(t) && first_held < 0) first_held = i;
  }
  EXPECT_EQ(first_held, 6);
}

// A stream of small samples fills a message slowly: the writer itself flushes once the
// oldest hold is half a period old, then holds again.
TEST(DdsLinger, AHoldIsBoundedByThePeriodOnTheWritingThread) {
  const auto period = milliseconds(100);
  Linger linger(period, [] {});
  // Writes 1 ms apart: once the mean gap is short they are held, from the first held one
  // until the first write half a period after it, which the writer flushes itself.
  Clock::time_point t = Clock::now(), held_since{};
  bool holding = false;
  int held = 0;
  for (int i = 0; i < 300; ++i) {
    t += milliseconds(1);
    const bool hold = linger.hold(t);
    if (hold && !holding) {
      holding = true;
      held_since = t;
    }
    if (holding && !hold) {
      EXPECT_EQ(t - held_since, period / 2) << "write " << i;
      EXPECT_EQ(held, 50);  // every write of that half period was held
      EXPECT_TRUE(linger.hold(t += milliseconds(1)));  // and a new hold begins
      return;
    }
    held += hold ? 1 : 0;
  }
  ADD_FAILURE() << "no write was flushed: holding " << holding << ", held " << held;
}

// The writes stop: the thread flushes what is held, not before a quarter period after the
// last write (it fires half a period after the timer's last push, which is less than a
// quarter period older than the last write).
TEST(DdsLinger, ItsThreadFlushesOnceTheWritesStop) {
  const auto period = milliseconds(100);
  std::atomic<std::int64_t> flushed_ns{0};
  Linger linger(period, [&] { flushed_ns = Clock::now().time_since_epoch().count(); });
  Clock::time_point last;
  bool held = false;
  for (int i = 0; i < 40; ++i) {
    last = Clock::now();
    held = linger.hold(last);
    std::this_thread::sleep_for(microseconds(100));
  }
  ASSERT_TRUE(held);
  for (int i = 0; i < 60000 && flushed_ns == 0; ++i) std::this_thread::sleep_for(milliseconds(1));
  ASSERT_NE(flushed_ns.load(), 0) << "no flush within a minute";
  EXPECT_EQ(linger.flushes(), 1u);
  const Clock::time_point at{Clock::duration(flushed_ns.load())};
  EXPECT_GE(at - last, period / 4);
}

// While writes go on, the thread is not woken and takes nothing from them: its timer is
// pushed back by the writes. The period is long beside the gaps, so only a writer stalled
// for a quarter of it (a machine loaded beyond reason) would let it fire.
TEST(DdsLinger, ItsThreadStaysAsleepWhileTheWritesGoOn) {
  std::atomic<int> flushes{0};
  Linger linger(std::chrono::seconds(1), [&] { ++flushes; });
  const Clock::time_point end = Clock::now() + milliseconds(600);
  int held = 0, writes = 0;
  while (Clock::now() < end) {
    held += linger.hold(Clock::now()) ? 1 : 0;
    ++writes;
    std::this_thread::sleep_for(microseconds(50));
  }
  EXPECT_GT(held, writes / 2);
  EXPECT_EQ(flushes.load(), 0);
}

}  // namespace
