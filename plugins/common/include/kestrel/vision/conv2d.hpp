// A 2-D convolution at stride 1 computed directly from its taps, for layers with few of them
// (the first layer of a small net: thesis Table 2.6's one layer of 7x7 kernels on a 28x28
// patch).
//
// A general convolution lays each image's windows out as a matrix (im2col) and multiplies it
// by the kernels. For a layer of a few kernels on one channel the layout costs as much as the
// product, and it does not shrink with the kernel count, so "selective kernels" (Table 2.8:
// keep 3 of 10) would save little. Here each output row is the sum of its taps' shifted input
// rows, eight pixels a vector: the cost is kernels x taps x pixels, plus a zero-padded copy
// of the input where the layer pads (read in place where it does not).
#pragma once

#include <vector>

namespace kestrel::vision {

struct Conv2dShape {
  int in_channels = 1;
  int out_channels = 1;
  int kernel_h = 1, kernel_w = 1;
  int dilation_h = 1, dilation_w = 1;
  int pad_top = 0, pad_left = 0, pad_bottom = 0, pad_right = 0;
};

class DirectConv2d {
 public:
  DirectConv2d() = default;
  // weights: out x in x kernel_h x kernel_w; bias: out values, or empty for none. Throws
  // std::invalid_argument when the sizes do not fit the shape.
  DirectConv2d(const Conv2dShape& shape, std::vector<float> weights, std::vector<float> bias);

  const Conv2dShape& shape() const { return s_; }
  // The output's size for an input of h x w; 0 or less when the kernel does not fit.
  int out_height(int h) const { return h + s_.pad_top + s_.pad_bottom - (s_.kernel_h - 1) * s_.dilation_h; }
  int out_width(int w) const { return w + s_.pad_left + s_.pad_right - (s_.kernel_w - 1) * s_.dilation_w; }

  // NCHW floats, contiguous: in is batch x in_channels x h x w, out batch x out_channels x
  // out_height(h) x out_width(w). out[n][o][y][x] = bias[o] + sum over c, ky, kx of
  // w[o][c][ky][kx] * in[n][c][y + ky * dilation_h - pad_top][x + kx * dilation_w - pad_left],
  // the input being zero outside; with relu, negative sums become 0. Not for concurrent calls
  // on one object (it keeps a padded copy of the image).
  void run(const float* in, int batch, int h, int w, float* out, bool relu);

 private:
  Conv2dShape s_;
  std::vector<float> weights_, bias_;
  std::vector<float> padded_;
};

}  // namespace kestrel::vision
