// A user payload type registered by name, as any plugin may define its own.
#pragma once

#include <Eigen/Core>
#include <kestrel/plugin.hpp>

namespace kestrel_test {
struct Value {
  std::int64_t v = 0;
};
}  // namespace kestrel_test

KESTREL_TYPE(kestrel_test::Value, "test.value");

namespace kestrel_test {
/// A block from the malloc family (or cv::fastMalloc), freed with `release`.
struct RawBlock {
  void* p = nullptr;
  std::size_t size = 0;
  void (*release)(void*) = nullptr;
  RawBlock() = default;
  RawBlock(const RawBlock&) = delete;
  RawBlock& operator=(const RawBlock&) = delete;
  ~RawBlock() {
    if (p) release(p);
  }
};

/// A block of memory of known size, made by test_alloc.
struct Blob {
  std::vector<std::uint8_t> bytes;
  cv::Mat mat;
  Eigen::MatrixXf eigen;
  std::shared_ptr<RawBlock> raw;  // shared, not const: test_hold may grow it
};
}  // namespace kestrel_test

KESTREL_TYPE(kestrel_test::Blob, "test.blob");
