#include "kestrel/vision/conv2d.hpp"

#include <algorithm>
#include <cstddef>
#include <cstring>
#include <stdexcept>
#include <string>
#include <utility>

// On x86-64 the loops are compiled twice, for AVX2 with FMA and for the baseline, and the
// loader picks one for the CPU (GCC's target_clones). Elsewhere (aarch64: NEON is the
// baseline) once.
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define KESTREL_CONV_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define KESTREL_CONV_CLONES
#endif

namespace kestrel::vision {
namespace {

constexpr int kLanes = 8;
constexpr int kBlock = 4;  // vectors of one row summed together: 4 accumulators, 32 pixels
using Vec = float __attribute__((vector_size(kLanes * sizeof(float))));

// Adds tap * p[0 .. kLanes - 1] to acc (an unaligned load; by reference, not by value, so
// that the baseline build's ABI does not depend on AVX).
[[gnu::always_inline]] inline void add_tap(Vec& acc, float tap, const float* p) {
  Vec v;
  std::memcpy(&v, p, sizeof v);
  acc += tap * v;
}

struct Plane {
  const float* in;  // the image (or its padded copy): channels planes of rows x pitch
  std::size_t channel_size;
  int pitch;
};

// Output row y of kernel w (channels x kh x kw taps): the B vectors of kLanes pixels that
// start at xs[0..B-1], stored at out + xs[b]; with part > 0 (a row narrower than a vector) only
// the first `part` pixels of the one vector are stored.
template <int B>
[[gnu::always_inline]] inline void row_block(const Plane& p, const Conv2dShape& s, const float* w,
                                             float bias, bool relu, int y, const int* xs,
                                             int part, float* out) {
  Vec acc[B];
#pragma GCC unroll 4
  for (int b = 0; b < B; ++b) acc[b] = Vec{} + bias;
  for (int c = 0; c < s.in_channels; ++c) {
    const float* plane = p.in + std::size_t(c) * p.channel_size;
    for (int ky = 0; ky < s.kernel_h; ++ky) {
      const float* row = plane + std::size_t(y + ky * s.dilation_h) * std::size_t(p.pitch);
      const float* taps = w + (c * s.kernel_h + ky) * s.kernel_w;
      for (int kx = 0; kx < s.kernel_w; ++kx) {
        const float tap = taps[kx];
        const float* src = row + kx * s.dilation_w;
#pragma GCC unroll 4
        for (int b = 0; b < B; ++b) add_tap(acc[b], tap, src + xs[b]);
      }
    }
  }
#pragma GCC unroll 4
  for (int b = 0; b < B; ++b) {
    if (relu) acc[b] = acc[b] > 0 ? acc[b] : Vec{};
    if (part > 0) {
      std::memcpy(out + xs[b], &acc[b], std::size_t(part) * sizeof(float));
    } else {
      std::memcpy(out + xs[b], &acc[b], sizeof(Vec));
    }
  }
}

// One image: every kernel, every output row, up to kBlock vectors at a time. The vectors of a
// row start every kLanes pixels, but the last one ends at the row's end: it overlaps the one
// before it (those pixels are summed twice, alike), and no vector reads or writes past its
// row. A row narrower than a vector is one vector read from the padded copy's margin.
KESTREL_CONV_CLONES void run_image(const Plane& p, const Conv2dShape& s, const float* weights,
                                   const float* bias, bool relu, int oh, int ow, float* out) {
  const int taps = s.in_channels * s.kernel_h * s.kernel_w;
  const int vectors = (ow + kLanes - 1) / kLanes;
  const int part = ow < kLanes ? ow : 0;
  for (int o = 0; o < s.out_channels; ++o) {
    const float* w = weights + std::size_t(o) * std::size_t(taps);
    const float b = bias ? bias[o] : 0.0f;
    float* plane = out + std::size_t(o) * std::size_t(oh) * std::size_t(ow);
    for (int y = 0; y < oh; ++y) {
      float* dst = plane + std::size_t(y) * std::size_t(ow);
      for (int v0 = 0; v0 < vectors; v0 += kBlock) {
        const int n = std::min(vectors - v0, kBlock);
        int xs[kBlock];
        for (int i = 0; i < n; ++i) xs[i] = part ? 0 : std::min((v0 + i) * kLanes, ow - kLanes);
        switch (n) {
          case 1: row_block<1>(p, s, w, b, relu, y, xs, part, dst); break;
          case 2: row_block<2>(p, s, w, b, relu, y, xs, part, dst); break;
          case 3: row_block<3>(p, s, w, b, relu, y, xs, part, dst); break;
          default: row_block<4>(p, s, w, b, relu, y, xs, part, dst); break;
        }
      }
    }
  }
}

}  // namespace

DirectConv2d::DirectConv2d(const Conv2dShape& shape, std::vector<float> weights,
                           std::vector<float> bias)
    : s_(shape), weights_(std::move(weights)), bias_(std::move(bias)) {
  auto fail = [](const std::string& what) {
    throw std::invalid_argument("direct convolution: " + what);
  };
  if (s_.in_channels < 1 || s_.out_channels < 1 || s_.kernel_h < 1 || s_.kernel_w < 1 ||
      s_.dilation_h < 1 || s_.dilation_w < 1) {
    fail("channels, kernel and dilation must be at least 1");
  }
  if (s_.pad_top < 0 || s_.pad_left < 0 || s_.pad_bottom < 0 || s_.pad_right < 0)
    fail("negative padding");
  const std::size_t want = std::size_t(s_.out_channels) * std::size_t(s_.in_channels) *
                           std::size_t(s_.kernel_h) * std::size_t(s_.kernel_w);
  if (weights_.size() != want) {
    fail(std::to_string(weights_.size()) + " weights for " + std::to_string(want) + " taps");
  }
  if (!bias_.empty() && bias_.size() != std::size_t(s_.out_channels)) {
    fail(std::to_string(bias_.size()) + " biases for " + std::to_string(s_.out_channels) +
         " kernels");
  }
}

void DirectConv2d::run(const float* in, int batch, int h, int w, float* out, bool relu) {
  const int oh = out_height(h), ow = out_width(w);
  if (batch <= 0 || oh <= 0 || ow <= 0) return;
  const std::size_t in_image = std::size_t(s_.in_channels) * std::size_t(h) * std::size_t(w);
  const std::size_t out_image = std::size_t(s_.out_channels) * std::size_t(oh) * std::size_t(ow);
  const float* bias = bias_.empty() ? nullptr : bias_.data();
  const bool padded = s_.pad_top || s_.pad_left || s_.pad_bottom || s_.pad_right || ow < kLanes;
  if (!padded) {
    // Read in place: no vector leaves its row (run_image).
    for (int n = 0; n < batch; ++n) {
      const Plane p{in + std::size_t(n) * in_image, std::size_t(h) * std::size_t(w), w};
      run_image(p, s_, weights_.data(), bias, relu, oh, ow, out + std::size_t(n) * out_image);
    }
    return;
  }
  // The padded copy: the padding's zeros round each image, and a row narrower than a vector
  // has kLanes - 1 more zeros after it for its one vector to read.
  const int rows = h + s_.pad_top + s_.pad_bottom;
  const int pitch = w + s_.pad_left + s_.pad_right + (ow < kLanes ? kLanes - 1 : 0);
  const std::size_t channel_size = std::size_t(rows) * std::size_t(pitch);
  padded_.assign(channel_size * std::size_t(s_.in_channels), 0.0f);
  const Plane p{padded_.data(), channel_size, pitch};
  for (int n = 0; n < batch; ++n) {
    const float* src = in + std::size_t(n) * in_image;
    for (int c = 0; c < s_.in_channels; ++c) {
      for (int y = 0; y < h; ++y) {
        std::memcpy(padded_.data() + std::size_t(c) * channel_size +
                        std::size_t(y + s_.pad_top) * std::size_t(pitch) + std::size_t(s_.pad_left),
                    src + (std::size_t(c) * std::size_t(h) + std::size_t(y)) * std::size_t(w),
                    std::size_t(w) * sizeof(float));
      }
    }
    run_image(p, s_, weights_.data(), bias, relu, oh, ow, out + std::size_t(n) * out_image);
  }
}

}  // namespace kestrel::vision
