// Buffers that come back: Context::reuse, pooled emit, scratch, sibling contexts, Recycle.
#include <gtest/gtest.h>

#include <condition_variable>
#include <deque>
#include <kestrel/error.hpp>
#include <kestrel/spec.hpp>
#include <kestrel/types.hpp>
#include <mutex>
#include <thread>

#include "../../core/src/context_access.hpp"
#include "test_util.hpp"

namespace {

using kestrel::Context;
using kestrel::Packet;
using kestrel::detail::ContextAccess;

kestrel::Spec node_spec() {
  kestrel::Spec s;
  s.input<kestrel::Image>("in");
  s.output<kestrel::Image>("image");
  s.output<kestrel::Features>("features");
  s.output<kestrel::Rois>("rois");
  s.output<kestrel::Attitude>("attitude");
  return s;
}

// What the node emitted in this call, taken from the context as an executor takes it.
std::vector<Packet> take_emitted(Context& ctx) {
  std::vector<Packet> out;
  for (auto& [port, p] : ContextAccess::emitted(ctx)) out.push_back(std::move(p));
  ContextAccess::emitted(ctx).clear();
  return out;
}

std::string error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const kestrel::Error& e) {
    return e.what();
  }
  return "";
}

// A frame of `value` everywhere, from the pool of port "image".
const uchar* emit_frame(Context& ctx, int value, cv::Size size = {64, 48}) {
  auto img = ctx.reuse<kestrel::Image>("image");
  img->mat.create(size, CV_8UC3);
  img->mat = cv::Scalar::all(value);
  img->encoding = "bgr8";
  const uchar* data = img->mat.data;
  ctx.emit("image", std::move(img));
  return data;
}

TEST(BufferPool, ReuseGivesBackTheSameBlockOnceThePacketIsDropped) {
  kestrel::Spec spec = node_spec();
  Context ctx("n", spec);
  const uchar* first = emit_frame(ctx, 1);
  auto held = take_emitted(ctx);
  ASSERT_EQ(held.size(), 1u);
  const void* first_object = held[0].payload.get();
  // Held downstream: the next frame gets another object and another block.
  const uchar* second = emit_frame(ctx, 2);
  EXPECT_NE(second, first);
  auto second_packets = take_emitted(ctx);
  EXPECT_NE(second_packets[0].payload.get(), first_object);
  EXPECT_EQ(held[0].as<kestrel::Image>()->mat.at<cv::Vec3b>(0, 0)[0], 1);  // untouched
  held.clear();  // every reader is done with the first frame
  EXPECT_EQ(ContextAccess::pool(ctx, 0).free_count(), 1u);
  const uchar* third = emit_frame(ctx, 3);
  EXPECT_EQ(third, first);  // its block, create() of the same size and type kept
  auto third_packets = take_emitted(ctx);
  EXPECT_EQ(third_packets[0].payload.get(), first_object);
  EXPECT_EQ(third_packets[0].as<kestrel::Image>()->mat.at<cv::Vec3b>(47, 63)[2], 3);
  EXPECT_EQ(third_packets[0].header.seq, 0u);
}

TEST(BufferPool, AMatSharedByAReaderIsNotOverwritten) {
  kestrel::Spec spec = node_spec();
  Context ctx("n", spec);
  const uchar* first = emit_frame(ctx, 7);
  cv::Mat roi, copy;
  {
    auto packets = take_emitted(ctx);
    const auto& mat = packets[0].as<kestrel::Image>()->mat;
    roi = mat(cv::Rect(8, 8, 16, 16));  // a reader keeps an ROI and a shallow copy
    copy = mat;
  }  // ... and drops the packet: the object is back in the pool, its block still shared
  EXPECT_EQ(ContextAccess::pool(ctx, 0).free_count(), 1u);
  const uchar* second = emit_frame(ctx, 9);
  EXPECT_NE(second, first);
  EXPECT_EQ(roi.at<cv::Vec3b>(0, 0), cv::Vec3b(7, 7, 7));
  EXPECT_EQ(copy.at<cv::Vec3b>(47, 63), cv::Vec3b(7, 7, 7));
  EXPECT_EQ(cv::countNonZero(copy.reshape(1) != 7), 0);
  take_emitted(ctx);
  // Once the reader lets go too, the block the pool has now is its own again.
  roi.release();
  copy.release();
  const uchar* third = emit_frame(ctx, 4);
  EXPECT_EQ(third, second);
}

TEST(BufferPool, ReuseKeepsTheCapacityOfVectors) {
  kestrel::Spec spec = node_spec();
  Context ctx("n", spec);
  auto f = ctx.reuse<kestrel::Features>("features");
  f->values.setConstant(32, 1.0f);
  const float* data = f->values.data();
  auto r = ctx.reuse<kestrel::Rois>("rois");
  r->boxes.assign(5, cv::Rect(1, 2, 3, 4));
  const cv::Rect* boxes = r->boxes.data();
  ctx.emit("features", std::move(f));
  ctx.emit("rois", std::move(r));
  take_emitted(ctx);
  auto f2 = ctx.reuse<kestrel::Features>("features");
  auto r2 = ctx.reuse<kestrel::Rois>("rois");
  EXPECT_EQ(f2->values.size(), 32);  // stale: the previous user's
  EXPECT_EQ(r2->boxes.size(), 5u);
  f2->values.resize(32);
  r2->boxes.clear();
  r2->boxes.resize(4);
  EXPECT_EQ(f2->values.data(), data);
  EXPECT_EQ(r2->boxes.data(), boxes);
}

TEST(BufferPool, ReuseAndPooledEmitAllocateNothingInSteadyState) {
  using kestrel::detail::AllocationCount;
  if (!AllocationCount::active()) GTEST_SKIP() << "a sanitizer owns the heap in this build";
  kestrel::Spec spec = node_spec();
  Context ctx("n", spec);
  std::vector<Packet> downstream;
  downstream.reserve(16);
  auto call = [&](int i) {
    ContextAccess::begin(ctx, {std::uint64_t(i), 0});
    auto img = ctx.reuse<kestrel::Image>("image");
    img->mat.create(48, 64, CV_8UC1);
    img->mat = cv::Scalar(i & 0xff);  // (setTo allocates in OpenCV, once a call)
    ctx.emit("image", std::move(img));
    auto f = ctx.reuse<kestrel::Features>("features");
    f->values.setConstant(16, float(i));
    ctx.emit("features", std::move(f));
    ctx.emit("attitude", kestrel::Attitude{0.1 * i, 0.2, 0.3});  // a value, moved into the pool
    // Downstream keeps each frame one call, as a queue would, then drops it.
    downstream.clear();
    for (auto& [port, p] : ContextAccess::emitted(ctx)) downstream.push_back(std::move(p));
    ContextAccess::emitted(ctx).clear();
  };
  for (int i = 0; i < 3; ++i) call(i);  // the pools fill
  std::uint64_t allocations;
  {
    AllocationCount count;
    for (int i = 3; i < 103; ++i) call(i);
    allocations = count.count();
  }
  EXPECT_EQ(allocations, 0u);
  ASSERT_EQ(downstream.size(), 3u);
  EXPECT_EQ(downstream[0].as<kestrel::Image>()->mat.at<uchar>(47, 63), 102);
  EXPECT_FLOAT_EQ(downstream[1].as<kestrel::Features>()->values[15], 102.0f);
  EXPECT_NEAR(downstream[2].as<kestrel::Attitude>()->roll, 10.2, 1e-9);
  EXPECT_EQ(downstream[2].header.seq, 102u);
  // Without the pools, the same calls allocate: the count sees what it should.
  {
    AllocationCount count;
    auto v = std::make_shared<std::vector<int>>(10);
    EXPECT_GE(count.count(), 2u);
  }
}

TEST(BufferPool, PooledEmitReusesTheObjectOfADroppedPacket) {
  kestrel::Spec spec = node_spec();
  Context ctx("n", spec);
  ctx.emit("attitude", kestrel::Attitude{1, 2, 3});
  const void* first = take_emitted(ctx)[0].payload.get();
  const kestrel::Attitude a{4, 5, 6};
  ctx.emit("attitude", a);  // an lvalue is copied in
  auto p = take_emitted(ctx);
  EXPECT_EQ(p[0].payload.get(), first);
  EXPECT_EQ(p[0].as<kestrel::Attitude>()->yaw, 6.0);
}

TEST(BufferPool, AWeakPointerKeepsTheObjectOut) {
  kestrel::Spec spec = node_spec();
  Context ctx("n", spec);
  auto f = ctx.reuse<kestrel::Features>("features");
  std::weak_ptr<kestrel::Features> weak = f;
  f.reset();
  EXPECT_EQ(ContextAccess::pool(ctx, 1).free_count(), 0u);
  weak.reset();
  EXPECT_EQ(ContextAccess::pool(ctx, 1).free_count(), 1u);
}

TEST(BufferPool, TheFreeListIsBounded) {
  kestrel::Spec spec = node_spec();
  Context ctx("n", spec);
  std::vector<std::shared_ptr<kestrel::Features>> held;
  for (int i = 0; i < 100; ++i) held.push_back(ctx.reuse<kestrel::Features>("features"));
  held.clear();
  EXPECT_EQ(ContextAccess::pool(ctx, 1).free_count(), kestrel::detail::PortPool::kMaxFree);
}

TEST(BufferPool, PacketsOutliveTheirContext) {
  kestrel::Spec spec = node_spec();
  std::vector<Packet> kept;
  {
    auto ctx = std::make_unique<Context>("n", spec);
    emit_frame(*ctx, 5);
    emit_frame(*ctx, 6);
    kept = take_emitted(*ctx);
    emit_frame(*ctx, 8);
    take_emitted(*ctx);  // dropped: a free object when the context goes
    auto sibling = ContextAccess::make_sibling(*ctx);
    ctx.reset();  // the sibling still holds the pools
    emit_frame(*sibling, 9);
    kept.push_back(take_emitted(*sibling)[0]);
  }  // every context gone, three objects still out
  ASSERT_EQ(kept.size(), 3u);
  EXPECT_EQ(kept[0].as<kestrel::Image>()->mat.at<cv::Vec3b>(1, 1)[1], 5);
  EXPECT_EQ(kept[1].as<kestrel::Image>()->mat.at<cv::Vec3b>(1, 1)[1], 6);
  EXPECT_EQ(kept[2].as<kestrel::Image>()->mat.at<cv::Vec3b>(1, 1)[1], 9);
  kept.pop_back();  // freed, not pooled: the pool is closed; the last one frees the pool
  kept.clear();
}

TEST(BufferPool, WrongPortOrTypeNamesTheNodeAndThePort) {
  kestrel::Spec spec = node_spec();
  Context ctx("tracker", spec);
  EXPECT_EQ(error_of([&] { ctx.reuse<kestrel::Image>("imag"); }),
            "node 'tracker': no output port 'imag' (did you mean 'image'?); outputs: image, "
            "features, rois, attitude");
  EXPECT_EQ(error_of([&] { ctx.reuse<kestrel::Features>("image"); }),
            "node 'tracker': output port 'image' carries another type than 'features'");
  // The same messages as emit's.
  EXPECT_EQ(error_of([&] { ctx.emit("image", kestrel::Features{}); }),
            "node 'tracker': output port 'image' carries another type than 'features'");
  EXPECT_EQ(error_of([&] { ctx.emit("imag", std::make_shared<kestrel::Image>()); }),
            error_of([&] { ctx.reuse<kestrel::Image>("imag"); }));
  EXPECT_TRUE(ContextAccess::emitted(ctx).empty());
}

TEST(BufferPool, ScratchIsPerContextTypeAndIndex) {
  kestrel::Spec spec = node_spec();
  Context ctx("n", spec);
  cv::Mat& a = ctx.scratch<cv::Mat>();
  cv::Mat& b = ctx.scratch<cv::Mat>(1);
  std::vector<float>& v = ctx.scratch<std::vector<float>>();
  EXPECT_NE(&a, &b);
  EXPECT_TRUE(a.empty());
  a.create(4, 4, CV_32F);
  v.assign(3, 2.5f);
  EXPECT_EQ(&ctx.scratch<cv::Mat>(), &a);
  EXPECT_EQ(ctx.scratch<cv::Mat>().data, a.data);
  EXPECT_EQ(&ctx.scratch<cv::Mat>(1), &b);
  EXPECT_EQ(ctx.scratch<std::vector<float>>().size(), 3u);
  EXPECT_EQ(ctx.scratch<int>(), 0);
  auto sibling = ContextAccess::make_sibling(ctx);
  EXPECT_NE(&sibling->scratch<cv::Mat>(), &a);
  EXPECT_TRUE(sibling->scratch<cv::Mat>().empty());
}

TEST(BufferPool, SiblingsShareThePoolsAndMetricsNotTheCall) {
  kestrel::Spec spec = node_spec();
  Context primary("ccd", spec);
  ContextAccess::set_connected(primary, 0, true);
  ContextAccess::set_connected(primary, 2, true);
  auto sibling = ContextAccess::make_sibling(primary);
  EXPECT_EQ(sibling->node_id(), "ccd");
  EXPECT_TRUE(sibling->connected("image"));
  EXPECT_FALSE(sibling->connected("features"));
  EXPECT_TRUE(sibling->connected("rois"));
  sibling->metric("accuracy", 0.75);
  primary.metric("frames", 3);
  auto m = ContextAccess::metrics(primary);
  EXPECT_EQ(m.at("accuracy"), 0.75);
  EXPECT_EQ(ContextAccess::metrics(*sibling).at("frames"), 3);
  // One pool: an object the sibling's packet held comes back to the primary.
  const uchar* block = emit_frame(*sibling, 1);
  take_emitted(*sibling);
  EXPECT_EQ(emit_frame(primary, 2), block);
  // Inputs, header and emitted list are each context's own.
  ContextAccess::begin(primary, {7, 70});
  ContextAccess::begin(*sibling, {8, 80});
  ContextAccess::input(primary, 0) = {{7, 70}, std::make_shared<const kestrel::Image>(), "image"};
  EXPECT_TRUE(primary.has("in"));
  EXPECT_FALSE(sibling->has("in"));
  EXPECT_EQ(primary.header().seq, 7u);
  EXPECT_EQ(sibling->header().seq, 8u);
  EXPECT_EQ(ContextAccess::emitted(primary).size(), 1u);
  EXPECT_TRUE(ContextAccess::emitted(*sibling).empty());
}

TEST(BufferPool, ReentrantIsDeclaredInTheSpec) {
  kestrel::Spec s;
  EXPECT_FALSE(s.is_reentrant());
  EXPECT_EQ(&s.reentrant(), &s);
  EXPECT_TRUE(s.is_reentrant());
  s.reentrant(false);
  EXPECT_FALSE(s.is_reentrant());
  // `kestrel plugins --json` carries it for every node type.
  auto plugins = kestrel::describe_plugins(*kestrel::test::registry());
  bool found = false;
  for (const auto& t : plugins) {
    ASSERT_TRUE(t.contains("reentrant")) << t["name"];
    if (t["name"] == "test_pass") {
      found = true;
      EXPECT_EQ(t["reentrant"], false);
    }
  }
  EXPECT_TRUE(found);
}

// Two sibling contexts on two threads take from one pool while a third thread, the readers',
// drops their packets; every packet a reader gets still holds what its writer wrote.
TEST(BufferPool, ConcurrentTakeAndReturn) {
  kestrel::Spec spec = node_spec();
  Context primary("n", spec);
  auto sibling = ContextAccess::make_sibling(primary);
  std::mutex mu;
  std::condition_variable cv;
  std::deque<Packet> queue;
  constexpr int kFrames = 2000;
  int done = 0;
  auto writer = [&](Context* ctx, int base) {
    for (int i = 0; i < kFrames; ++i) {
      const int v = (base + i) & 0xff;
      emit_frame(*ctx, v, {32, 8});
      auto packets = take_emitted(*ctx);
      std::lock_guard lock(mu);
      queue.push_back(std::move(packets[0]));
      cv.notify_one();
    }
    std::lock_guard lock(mu);
    ++done;
    cv.notify_one();
  };
  int bad = 0, read = 0;
  std::thread reader([&] {
    for (;;) {
      Packet p;
      {
        std::unique_lock lock(mu);
        cv.wait(lock, [&] { return !queue.empty() || done == 2; });
        if (queue.empty()) return;
        p = std::move(queue.front());
        queue.pop_front();
      }
      const cv::Mat& m = p.as<kestrel::Image>()->mat;
      const uchar v = m.data[0];
      if (cv::countNonZero(m.reshape(1) != v) != 0) ++bad;
      ++read;
    }  // p dropped here, on this thread
  });
  std::thread a(writer, &primary, 0), b(writer, sibling.get(), 100);
  a.join();
  b.join();
  reader.join();
  EXPECT_EQ(read, 2 * kFrames);
  EXPECT_EQ(bad, 0);
  EXPECT_LE(ContextAccess::pool(primary, 0).free_count(), kestrel::detail::PortPool::kMaxFree);
  EXPECT_GE(ContextAccess::pool(primary, 0).free_count(), 1u);
}

}  // namespace
