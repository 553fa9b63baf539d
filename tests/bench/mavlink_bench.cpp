// The MAVLink link's cost (thesis ch. 3: setpoints to the Pixhawk): framing a
// SET_POSITION_TARGET_LOCAL_NED, parsing a stream of them, and sending each over UDP on
// loopback to a socket that reads and parses it, one at a time: the messages per second the
// link sustains on one core.
#include <benchmark/benchmark.h>

#include <kestrel/link/endpoint.hpp>
#include <kestrel/link/mavlink.hpp>
#include <span>
#include <string>
#include <vector>

namespace ml = kestrel::mavlink;

namespace {

ml::Message setpoint(int i) {
  return ml::SetPositionTargetLocalNed::body_velocity(0.5f + 0.001f * float(i % 100), -0.2f, 0,
                                                      0.1f, 1, 1, std::uint32_t(i));
}

void Encode(benchmark::State& state) {
  ml::Encoder encoder(1, 191);
  std::vector<std::uint8_t> out;
  int i = 0;
  for (auto _ : state) {
    out.clear();
    encoder.encode(setpoint(i++), out);
    benchmark::DoNotOptimize(out.data());
  }
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(Encode);

void Parse(benchmark::State& state) {
  ml::Encoder encoder(1, 1);
  std::vector<std::uint8_t> stream;
  for (int i = 0; i < 1000; ++i) encoder.encode(setpoint(i), stream);
  std::int64_t frames = 0;
  for (auto _ : state) {
    ml::Parser parser;
    parser.feed(stream, [&](const ml::Frame& f) { frames += f.msgid != 0; });
  }
  if (frames != 1000 * state.iterations()) state.SkipWithError("frames lost");
  state.SetItemsProcessed(frames);
}
BENCHMARK(Parse);

void UdpLoopback(benchmark::State& state) {
  kestrel::link::Endpoint in("udpin:0");
  kestrel::link::Endpoint out("udp:127.0.0.1:" + std::to_string(in.local_port()));
  ml::Encoder encoder(1, 191);
  ml::Parser parser;
  std::vector<std::uint8_t> frame, buf(2048);
  std::int64_t received = 0;
  int i = 0;
  for (auto _ : state) {
    frame.clear();
    encoder.encode(setpoint(i++), frame);
    out.send(frame);
    std::size_t n = in.receive(buf, std::chrono::milliseconds(100));
    parser.feed(std::span(buf.data(), n), [&](const ml::Frame&) { ++received; });
  }
  if (received != state.iterations()) state.SkipWithError("messages lost on loopback");
  state.SetItemsProcessed(received);
}
BENCHMARK(UdpLoopback)->UseRealTime();

}  // namespace
