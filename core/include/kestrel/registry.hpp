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

/// The plugin registry. Search order: explicit directories (--plugin-path), then
/// KESTREL_PLUGIN_PATH (':'-separated), then the plugin folder beside the core library (the
/// build tree or an install), then the install prefix. A plugin found again in a later
/// directory under the same plugin name is shadowed by the first; two plugins defining one
/// node type, a file that is not a Kestrel plugin and an ABI mismatch are errors naming the
/// files. Libraries stay loaded while any node made from them lives.
class KESTREL_API Registry {
 public:
  Registry();
  ~Registry();
  Registry(const Registry&) = delete;
  Registry& operator=(const Registry&) = delete;

  /// The directories searched for `explicit_dirs`, in order.
  static std::vector<SearchDir> search_dirs(const std::vector<std::string>& explicit_dirs);

  /// Loads every plugin found in `dirs`. Throws Error(kPlugin) on the first bad file.
  void load(const std::vector<SearchDir>& dirs);
  /// Loads one shared object. Throws Error(kPlugin) naming the file.
  void load_file(const std::filesystem::path& file);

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
  std::vector<std::shared_ptr<Library>> libraries_;
  std::vector<std::unique_ptr<Entry>> entries_;
  std::vector<SearchDir> searched_;
};

}  // namespace kestrel
