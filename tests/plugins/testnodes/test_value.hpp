// A user payload type registered by name, as any plugin may define its own.
#pragma once

#include <kestrel/plugin.hpp>

namespace kestrel_test {
struct Value {
  std::int64_t v = 0;
};
}  // namespace kestrel_test

KESTREL_TYPE(kestrel_test::Value, "test.value");

namespace kestrel_test {
/// A block of memory of known size, made by test_alloc.
struct Blob {
  std::vector<std::uint8_t> bytes;
  cv::Mat mat;
};
}  // namespace kestrel_test

KESTREL_TYPE(kestrel_test::Blob, "test.blob");
