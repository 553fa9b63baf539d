// Finds plugin shared objects, checks them and makes nodes from them.
#pragma once

#include <filesystem>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "kestrel/api.hpp"
#include "kestrel/node.hpp"
#include "kestrel/spec.hpp"

namespace kestrel {

struct NodeFactory;

/// One node type offered by a loaded plugin.
struct NodeType {
  std::string name;
  Spec spec;
  std::string plugin;          ///< plugin name
  std::string plugin_version;  ///< plugin version
  std::filesystem::path file;  ///< the shared object that defines it
};

/// A directory the registry searches, and why.
struct SearchDir {
  std::filesystem::path dir;
  std::string origin;  ///< "--plugin-path", "KESTREL_PLUGIN_PATH", "build tree", ...
  bool required;       ///< a missing required directory is an error
};

/// A shared object on the search path that was not loaded, and why.
struct PluginFailure {
  std::filesystem::path file;
  std::string reason;
};

/// The plugin registry. Search order: explicit directories (--plugin-path), then
/// KESTREL_PLUGIN_PATH (':'-separated), then the plugin folder beside the core library (the
/// build tree or an install), then the install prefix. A plugin found again in a later
/// directory under the same plugin name is shadowed by the first; two plugins defining one
/// node type are an error naming both files. A file that cannot be loaded (not a Kestrel
/// plugin, another ABI, truncated, no node types) is a warning and a PluginFailure: a graph
/// that needs a node type no loaded plugin has gets an error naming those files. Libraries
/// stay loaded while any node made from them lives.
class KESTREL_API Registry {
 public:
  Registry();
  ~Registry();
  Registry(const Registry&) = delete;
  Registry& operator=(const Registry&) = delete;

  /// The directories searched for `explicit_dirs`, in order.
  static std::vector<SearchDir> search_dirs(const std::vector<std::string>& explicit_dirs);

  /// Loads every plugin found in `dirs`; a file that cannot be loaded is logged as a warning
  /// and recorded in failures(). Throws Error(kPlugin) for a missing required directory and
  /// for a node type defined twice.
  void load(const std::vector<SearchDir>& dirs);
  /// Loads one shared object. Throws Error(kPlugin) naming the file and why it was refused.
  void load_file(const std::filesystem::path& file);
  /// The files load() refused, in search order.
  const std::vector<PluginFailure>& failures() const { return failures_; }
  /// "; plugins that failed to load: 'FILE' (REASON); ..." for an unknown-type error, or "".
  std::string failures_note() const;

  /// The node type called `name`, or null.
  const NodeType* find(std::string_view name) const;
  /// Every node type, sorted by name.
  std::vector<const NodeType*> types() const;
  /// The directories actually searched by the last load().
  const std::vector<SearchDir>& searched() const { return searched_; }

  /// A new node of `type`. The node keeps its shared object loaded.
  std::shared_ptr<Node> create(const NodeType& type) const;

 private:
  struct Library;
  struct Entry;
  /// Loads `file`: "" when loaded (or shadowed), else why not. Throws for a duplicate type.
  std::string try_load(const std::filesystem::path& file);
  std::vector<std::shared_ptr<Library>> libraries_;
  std::vector<std::unique_ptr<Entry>> entries_;
  std::vector<SearchDir> searched_;
  std::vector<PluginFailure> failures_;
};

}  // namespace kestrel
