// A plugin record claiming another ABI version: the registry must refuse it by name.
#include <kestrel/plugin.hpp>

namespace {
const kestrel::PluginInfo* info() {
  static const kestrel::PluginInfo record{
      kestrel::kAbiVersion + 41, kestrel::kPluginMagic, "wrong_abi", "1.0", nullptr, 0};
  return &record;
}
}  // namespace

BOOST_DLL_ALIAS(info, kestrel_plugin)
