// The one header a plugin author includes.
//
// @code
// #include <kestrel/plugin.hpp>
//
// class Invert final : public kestrel::Node {
//  public:
//   static void describe(kestrel::Spec& s) {
//     s.doc("Inverts an 8-bit image.");
//     s.input<kestrel::Image>("image");
//     s.output<kestrel::Image>("image");
//   }
//   void process(kestrel::Context& ctx) override {
//     auto in = ctx.input<kestrel::Image>("image");
//     kestrel::Image out{255 - in->mat, in->encoding};
//     ctx.emit("image", std::move(out));
//   }
// };
// KESTREL_NODE(Invert, "invert");
// @endcode
//
// Each plugin shared object also has one KESTREL_PLUGIN(name, version) line; CMake's
// kestrel_add_plugin() writes it for you.
#pragma once

#include <boost/dll/alias.hpp>
#include <cstddef>
#include <cstdint>
#include <vector>

#include "kestrel/api.hpp"
#include "kestrel/clock.hpp"
#include "kestrel/context.hpp"
#include "kestrel/error.hpp"
#include "kestrel/log.hpp"
#include "kestrel/node.hpp"
#include "kestrel/packet.hpp"
#include "kestrel/params.hpp"
#include "kestrel/spec.hpp"
#include "kestrel/types.hpp"

namespace kestrel {

/// How the runner makes one node type of a plugin.
struct NodeFactory {
  const char* name;
  void (*describe)(Spec&);
  Node* (*create)();
};

/// Marks a PluginInfo record, so that an unrelated symbol of the same name is not trusted.
inline constexpr std::uint32_t kPluginMagic = 0x4b535452;  // "KSTR"

/// What a plugin's exported alias returns. `abi_version` stays the first member in every
/// ABI version, so the runner can read it before trusting the rest.
struct PluginInfo {
  std::uint32_t abi_version;
  std::uint32_t magic;
  const char* name;
  const char* version;
  const NodeFactory* nodes;
  std::size_t node_count;
};

/// Name of the Boost.DLL alias every plugin exports.
inline constexpr const char* kPluginAlias = "kestrel_plugin";

namespace detail {
// Hidden visibility makes this list private to each plugin shared object.
inline std::vector<NodeFactory>& plugin_nodes() {
  static std::vector<NodeFactory> nodes;
  return nodes;
}
struct NodeRegistrar {
  explicit NodeRegistrar(NodeFactory f) { plugin_nodes().push_back(f); }
};
}  // namespace detail

}  // namespace kestrel

#define KESTREL_CONCAT_INNER(a, b) a##b
#define KESTREL_CONCAT(a, b) KESTREL_CONCAT_INNER(a, b)

/// Registers node class `Class` under graph type name `Name` in this plugin. The registrar's
/// name comes from __COUNTER__, not __LINE__: two nodes on the same line of two files built as
/// one translation unit (a unity build) stay two.
#define KESTREL_NODE(Class, Name)                                                   \
  namespace {                                                                       \
  const ::kestrel::detail::NodeRegistrar KESTREL_CONCAT(kestrel_node_, __COUNTER__){ \
      ::kestrel::NodeFactory{Name, &Class::describe,                                \
                             []() -> ::kestrel::Node* { return new Class(); }}};    \
  }

/// Defines the plugin's exported entry point: once per shared object.
#define KESTREL_PLUGIN(Name, Version)                                                    \
  namespace kestrel_plugin_entry {                                                       \
  const ::kestrel::PluginInfo* info() {                                                  \
    static const ::kestrel::PluginInfo record{::kestrel::kAbiVersion,                    \
                                              ::kestrel::kPluginMagic,                   \
                                              Name,                                      \
                                              Version,                                   \
                                              ::kestrel::detail::plugin_nodes().data(),  \
                                              ::kestrel::detail::plugin_nodes().size()}; \
    return &record;                                                                      \
  }                                                                                      \
  }                                                                                      \
  BOOST_DLL_ALIAS(kestrel_plugin_entry::info, kestrel_plugin)
