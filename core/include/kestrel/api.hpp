// Export macros and the plugin ABI version.
#pragma once

#include <cstdint>

#if defined(__GNUC__)
#define KESTREL_API __attribute__((visibility("default")))
#else
#define KESTREL_API
#endif

namespace kestrel {

/// Version of the binary interface between the runner and plugins. A plugin built against
/// another ABI version is refused at load time with both versions named. Bump it whenever a
/// public class layout, a virtual function or the PluginInfo record changes.
inline constexpr std::uint32_t kAbiVersion = 6;  // 6: Context::queued()

/// Version of the Kestrel SDK (the project version).
inline constexpr const char* kVersion = "0.1.0";

}  // namespace kestrel
