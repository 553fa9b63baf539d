// The DDS subscriber's hand-off from Cyclone DDS's threads to the node's (kestrel::dds::Inbox):
// oldest first, the newest kept, buffers that go round, wake-ups, and producers on threads of
// their own (run under TSan with the executor tests).
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdint>
#include <kestrel/dds/inbox.hpp>
#include <thread>
#include <vector>

namespace {

using kestrel::dds::Inbox;
using Clock = std::chrono::steady_clock;

struct Value {
  int producer = -1;
  std::uint64_t seq = 0;
  std::vector<std::uint8_t> data;
};

void put(Inbox<Value>& inbox, int producer, std::uint64_t seq, std::size_t bytes = 16) {
  Value* v = inbox.begin();
  v->producer = producer;
  v->seq = seq;
  v->data.assign(bytes, static_cast<std::uint8_t>(seq));
  inbox.commit(v);
}

// Puts one value from a thread of its own once the consumer sleeps (sleeps() counts a wait
// as it begins, under the lock that the wait then releases), while this thread waits for
// it; how long that wait took.
Clock::duration wait_for_one_put_asleep(Inbox<Value>& inbox, std::uint64_t seq) {
  std::thread producer([&inbox, seq] {
    while (inbox.sleeps() == 0) std::this_thread::yield();
    put(inbox, 1, seq);
  });
  const auto before = Clock::now();
  EXPECT_TRUE(inbox.wait_until(before + std::chrono::seconds(60)));
  const auto waited = Clock::now() - before;
  producer.join();
  return waited;
}

// Puts values 1..n `gap` apart and takes them all: the inbox's mean gap is then the stream's
// (nearly: it starts at the hold and moves an eighth of the way a value).
void stream_and_drain(Inbox<Value>& inbox, std::uint64_t n, std::chrono::milliseconds gap) {
  for (std::uint64_t s = 1; s <= n; ++s) {
    put(inbox, 0, s);
    std::this_thread::sleep_for(gap);
  }
  Value got;
  while (inbox.take(got)) {
  }
}

TEST(DdsInbox, TakesOldestFirstAndKeepsTheNewestWhenFull) {
  Inbox<Value> inbox(3);
  for (std::uint64_t s = 1; s <= 5; ++s) put(inbox, 0, s);
  EXPECT_EQ(inbox.waiting(), 3u);
  EXPECT_EQ(inbox.dropped(), 2u);  // 1 and 2 made room for 4 and 5
  Value got;
  std::vector<std::uint64_t> seqs;
  while (inbox.take(got)) {
    seqs.push_back(got.seq);
    EXPECT_EQ(got.data.size(), 16u);
    EXPECT_EQ(got.data[15], static_cast<std::uint8_t>(got.seq));
  }
  EXPECT_EQ(seqs, (std::vector<std::uint64_t>{3, 4, 5}));
  EXPECT_FALSE(inbox.take(got));
  EXPECT_EQ(got.seq, 5u);  // a take that finds nothing leaves the value as it was
}

TEST(DdsInbox, ACapacityOfZeroKeepsOne) {
  Inbox<Value> inbox(0);
  put(inbox, 0, 1);
  put(inbox, 0, 2);
  Value got;
  ASSERT_TRUE(inbox.take(got));
  EXPECT_EQ(got.seq, 2u);
  EXPECT_EQ(inbox.dropped(), 1u);
}

TEST(DdsInbox, BuffersGoRoundBetweenTheConsumerAndTheSlots) {
  Inbox<Value> inbox(2);
  Value mine;
  mine.data.resize(4096);
  const std::uint8_t* my_block = mine.data.data();
  put(inbox, 0, 1, 4096);
  ASSERT_TRUE(inbox.take(mine));  // the slot now holds my old block
  const std::uint8_t* its_block = mine.data.data();
  EXPECT_NE(its_block, my_block);
  // The next value is filled into the slot that took my block: assign() of the same size
  // keeps it, so nothing is allocated.
  put(inbox, 0, 2, 4096);
  Value again;
  ASSERT_TRUE(inbox.take(again));
  EXPECT_EQ(again.data.data(), my_block);
  EXPECT_EQ(again.seq, 2u);
}

// Under policy latest (capacity 1): while a new frame is being copied in, the one waiting can
// still be taken, and nothing counts as dropped until the new one is committed.
TEST(DdsInbox, AValueBeingFilledDropsNothingYet) {
  Inbox<Value> inbox(1);
  put(inbox, 0, 1);
  Value* filling = inbox.begin();
  EXPECT_EQ(inbox.waiting(), 1u);
  EXPECT_EQ(inbox.dropped(), 0u);
  Value got;
  ASSERT_TRUE(inbox.take(got));
  EXPECT_EQ(got.seq, 1u);
  filling->seq = 2;
  inbox.commit(filling);
  put(inbox, 0, 3);  // replaces 2, which nobody took
  ASSERT_TRUE(inbox.take(got));
  EXPECT_EQ(got.seq, 3u);
  EXPECT_EQ(inbox.dropped(), 1u);
}

TEST(DdsInbox, WaitReturnsForAValueOrAPokeAndOtherwiseAtItsDeadline) {
  Inbox<Value> inbox(2);
  // Nothing: the deadline passes.
  const auto before = Clock::now();
  EXPECT_FALSE(inbox.wait_until(before + std::chrono::milliseconds(20)));
  EXPECT_GE(Clock::now() - before, std::chrono::milliseconds(20));
  // A poke wakes one wait, and only one.
  inbox.poke();
  EXPECT_TRUE(inbox.wait_until(Clock::now() + std::chrono::seconds(60)));
  EXPECT_FALSE(inbox.wait_until(Clock::now() + std::chrono::milliseconds(1)));
  // A value from another thread wakes a wait that has no deadline to speak of.
  std::thread producer([&] { put(inbox, 1, 7); });
  EXPECT_TRUE(inbox.wait_until(Clock::now() + std::chrono::seconds(60)));
  producer.join();
  Value got;
  ASSERT_TRUE(inbox.take(got));
  EXPECT_EQ(got.seq, 7u);
  // A value waiting already: the wait returns at once, however often.
  put(inbox, 1, 8);
  EXPECT_TRUE(inbox.wait_until(Clock::now() + std::chrono::seconds(60)));
  EXPECT_TRUE(inbox.wait_until(Clock::now() + std::chrono::seconds(60)));
}

// While values come far apart, each wakes the consumer at once: a wait that would share a
// wake must not hold a value back when no other is expected. The hold is 3 s; the mean gap
// starts at the hold, and three values 20 ms apart leave it above 2 s, so fewer than two are
// expected within the hold.
TEST(DdsInbox, ValuesFarApartWakeTheConsumerEachAtOnce) {
  Inbox<Value> inbox(32, 8, std::chrono::seconds(3));
  for (std::uint64_t s = 1; s <= 3; ++s) {
    put(inbox, 0, s);  // before the consumer waits: the wait returns at once
    Value got;
    EXPECT_TRUE(inbox.wait_until(Clock::now() + std::chrono::seconds(60)));
    ASSERT_TRUE(inbox.take(got));
    EXPECT_EQ(got.seq, s);
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_EQ(inbox.sleeps(), 0u);  // each found its value waiting
  // A value from another thread once the consumer sleeps: the wait ends once it is there.
  const auto waited = wait_for_one_put_asleep(inbox, 4);
  EXPECT_EQ(inbox.waiting(), 1u);
  EXPECT_EQ(inbox.sleeps(), 1u);
  EXPECT_LT(waited, std::chrono::milliseconds(1500));  // held, it would have waited 3 s
}

// A producer that puts values 20 µs apart: a wait shares its wake among several (about as
// many as come within the hold, at most the batch). Without a hold each value may wake the
// consumer. Timing-free checks only: with the hold the consumer sleeps far less often than
// once a value, takes batches of the batch size, and loses nothing it was not too late for.
TEST(DdsInbox, ValuesCloseTogetherShareAWake) {
  constexpr std::uint64_t kValues = 4000;
  std::uint64_t sleeps[2] = {0, 0};
  for (const bool coalesce : {true, false}) {
    Inbox<Value> inbox(1024, 8,
                       coalesce ? std::chrono::microseconds(2000) : std::chrono::microseconds(0));
    std::thread producer([&] {
      auto next = Clock::now();
      for (std::uint64_t s = 1; s <= kValues; ++s) {
        next += std::chrono::microseconds(20);
        while (Clock::now() < next) {
        }
        put(inbox, 0, s);
      }
    });
    std::uint64_t taken = 0, last = 0, most = 0;
    bool ordered = true;
    Value got;
    while (last < kValues) {
      std::uint64_t batch = 0;
      while (inbox.take(got)) {
        ordered = ordered && got.seq > last;
        last = got.seq;
        ++taken;
        ++batch;
      }
      most = std::max(most, batch);
      if (last < kValues) inbox.wait_until(Clock::now() + std::chrono::seconds(60));
    }
    producer.join();
    sleeps[coalesce] = inbox.sleeps();
    EXPECT_TRUE(ordered) << "coalesce " << coalesce;
    EXPECT_EQ(taken + inbox.dropped(), kValues);
    if (coalesce) {
      // A loaded machine may wake the consumer late and find more, never fewer before the
      // hold's end.
      EXPECT_LT(inbox.sleeps(), kValues / 3);
      EXPECT_GE(most, 8u);
    }
  }
  std::printf("sleeps for %llu values 20 us apart: %llu with a 2 ms hold, %llu without\n",
              static_cast<unsigned long long>(kValues),
              static_cast<unsigned long long>(sleeps[1]),
              static_cast<unsigned long long>(sleeps[0]));
}

// A burst that stops short of the batch is held for the hold, not for the wait's deadline.
TEST(DdsInbox, AShortBurstIsHeldUntilTheHoldEnds) {
  Inbox<Value> inbox(64, 16, std::chrono::milliseconds(200));
  // Sixteen values about 1 ms apart bring the mean gap (it starts at the hold) to some 25 ms:
  // several are expected within the hold.
  stream_and_drain(inbox, 16, std::chrono::milliseconds(1));
  const auto waited = wait_for_one_put_asleep(inbox, 17);  // one more, then nothing
  Value got;
  ASSERT_TRUE(inbox.take(got));
  EXPECT_EQ(got.seq, 17u);
  // It waited for more until the hold's end, then gave up with the one: well before the
  // deadline of 60 s.
  EXPECT_GE(waited, std::chrono::milliseconds(190));
  EXPECT_LT(waited, std::chrono::seconds(30));
  EXPECT_EQ(inbox.sleeps(), 1u);
}

// While values come fast, a shared wake lasts until a quarter of the queue waits or the hold
// ends: short of that the consumer's own timer wakes it, and no producer makes a wake-up call
// for it. Values 10 ms apart with a 200 ms hold bring the mean gap to some 18 ms (about ten
// expected within the hold); then fifteen come at once, one short of the batch of 16, and
// the consumer wakes only at the hold's end, with all of them.
TEST(DdsInbox, AWakeShortOfTheBatchLastsUntilTheHoldEnds) {
  Inbox<Value> inbox(64, 16, std::chrono::milliseconds(200));
  stream_and_drain(inbox, 24, std::chrono::milliseconds(10));
  std::thread producer([&inbox] {
    while (inbox.sleeps() == 0) std::this_thread::yield();
    for (std::uint64_t s = 25; s < 40; ++s) put(inbox, 1, s);
  });
  const auto before = Clock::now();
  EXPECT_TRUE(inbox.wait_until(before + std::chrono::seconds(60)));
  const auto waited = Clock::now() - before;
  producer.join();
  EXPECT_EQ(inbox.waiting(), 15u);
  EXPECT_GE(waited, std::chrono::milliseconds(190));
  EXPECT_LT(waited, std::chrono::seconds(30));
  EXPECT_EQ(inbox.sleeps(), 1u);
}

// Two producers fill at once while the consumer takes: every value is taken whole, each
// producer's in its order, and taken + dropped is what was put.
TEST(DdsInbox, ProducersOnTheirOwnThreadsAndOneConsumer) {
  constexpr int kProducers = 2;
  constexpr std::uint64_t kEach = 20000;
  Inbox<Value> inbox(4);
  std::atomic<int> done{0};
  std::vector<std::thread> producers;
  for (int p = 0; p < kProducers; ++p) {
    producers.emplace_back([&, p] {
      for (std::uint64_t s = 1; s <= kEach; ++s) put(inbox, p, s, 64 + s % 64);
      done.fetch_add(1);
    });
  }
  std::uint64_t taken = 0;
  std::uint64_t last[kProducers] = {0, 0};
  bool whole = true, ordered = true;
  Value got;
  for (;;) {
    if (inbox.take(got)) {
      ++taken;
      whole = whole && got.data.size() == 64 + got.seq % 64 &&
              got.data.back() == static_cast<std::uint8_t>(got.seq) &&
              got.data.front() == static_cast<std::uint8_t>(got.seq);
      ordered = ordered && got.seq > last[got.producer];
      last[got.producer] = got.seq;
      continue;
    }
    if (done.load() == kProducers && inbox.waiting() == 0) break;
    inbox.wait_until(Clock::now() + std::chrono::milliseconds(10));
  }
  for (auto& t : producers) t.join();
  EXPECT_TRUE(whole);
  EXPECT_TRUE(ordered);
  // The last value put is never dropped: nothing came after it to make room for.
  EXPECT_TRUE(last[0] == kEach || last[1] == kEach) << last[0] << " " << last[1];
  EXPECT_EQ(taken + inbox.dropped(), kProducers * kEach);
  EXPECT_GT(taken, 0u);
}

}  // namespace
