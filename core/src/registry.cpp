#include "kestrel/registry.hpp"

#include <dlfcn.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <boost/dll/runtime_symbol_info.hpp>
#include <boost/dll/shared_library.hpp>
#include <cstdlib>
#include <set>
#include <sstream>

#include "kestrel/error.hpp"
#include "kestrel/plugin.hpp"

namespace fs = std::filesystem;

namespace kestrel {

struct Registry::Library {
  boost::dll::shared_library lib;
  std::string name, version;
  fs::path file;
};

struct Registry::Entry {
  NodeType type;
  NodeFactory factory;
  std::shared_ptr<Library> library;
};

Registry::Registry() = default;
Registry::~Registry() = default;

namespace {

// The plugin folder beside the core library: <libdir>/kestrel/plugins, in the build tree and
// in an install alike.
fs::path beside_core_library() {
  boost::dll::fs::error_code ec;
  fs::path lib = boost::dll::this_line_location(ec);
  if (ec) return {};
  return lib.parent_path() / "kestrel" / "plugins";
}

std::string canonical_or_plain(const fs::path& p) {
  std::error_code ec;
  fs::path c = fs::weakly_canonical(p, ec);
  return (ec ? p : c).string();
}

}  // namespace

std::vector<SearchDir> Registry::search_dirs(const std::vector<std::string>& explicit_dirs) {
  std::vector<SearchDir> dirs;
  for (const auto& d : explicit_dirs) dirs.push_back({d, "--plugin-path", true});
  if (const char* env = std::getenv("KESTREL_PLUGIN_PATH"); env && *env) {
    std::stringstream ss(env);
    std::string d;
    while (std::getline(ss, d, ':')) {
      if (!d.empty()) dirs.push_back({d, "KESTREL_PLUGIN_PATH", true});
    }
  }
  if (fs::path b = beside_core_library(); !b.empty()) {
    dirs.push_back({b, "the core library's folder", false});
  }
#ifdef KESTREL_INSTALL_PLUGIN_DIR
  dirs.push_back({KESTREL_INSTALL_PLUGIN_DIR, "the install prefix", false});
#endif
  // The same folder reached twice (build tree == install prefix, say) is searched once.
  std::set<std::string> seen;
  std::vector<SearchDir> unique;
  for (auto& d : dirs) {
    if (seen.insert(canonical_or_plain(d.dir)).second) unique.push_back(std::move(d));
  }
  return unique;
}

void Registry::load(const std::vector<SearchDir>& dirs) {
  for (const auto& d : dirs) {
    std::error_code ec;
    if (!fs::is_directory(d.dir, ec)) {
      if (d.required) {
        throw Error(ErrorCode::kPlugin, "plugin directory '" + d.dir.string() + "' (from " +
                                            d.origin + ") does not exist or is not a folder");
      }
      continue;
    }
    searched_.push_back(d);
    std::vector<fs::path> files;
    for (const auto& e : fs::directory_iterator(d.dir, ec)) {
      if (e.is_regular_file() && e.path().extension() == ".so") files.push_back(e.path());
    }
    std::sort(files.begin(), files.end());
    for (const auto& f : files) load_file(f);
  }
}

void Registry::load_file(const fs::path& file) {
  auto library = std::make_shared<Library>();
  library->file = file;
  try {
    // RTLD_NODELETE keeps the code mapped even after the last handle goes: payload deleters
    // and type names of packets a user kept past the graph still point into it.
    auto mode = boost::dll::load_mode::rtld_lazy | boost::dll::load_mode::rtld_local |
                static_cast<boost::dll::load_mode::type>(RTLD_NODELETE);
    library->lib.load(boost::dll::fs::path(file), mode);
  } catch (const std::exception& e) {
    throw Error(ErrorCode::kPlugin, "cannot load plugin file '" + file.string() + "': " + e.what());
  }
  if (!library->lib.has(kPluginAlias)) {
    throw Error(ErrorCode::kPlugin, "'" + file.string() +
                                        "' is not a Kestrel plugin: it exports no '" +
                                        kPluginAlias + "' entry (see KESTREL_PLUGIN)");
  }
  const PluginInfo* info = library->lib.get_alias<const PluginInfo*()>(kPluginAlias)();
  if (info == nullptr) {
    throw Error(ErrorCode::kPlugin, "'" + file.string() + "' returned no plugin record");
  }
  if (info->abi_version != kAbiVersion) {
    throw Error(ErrorCode::kPlugin,
                "plugin '" + file.string() + "' was built for Kestrel ABI version " +
                    std::to_string(info->abi_version) + ", but this runner has ABI version " +
                    std::to_string(kAbiVersion) + "; rebuild the plugin against this SDK");
  }
  if (info->magic != kPluginMagic) {
    throw Error(ErrorCode::kPlugin, "'" + file.string() + "' has a corrupt plugin record");
  }
  library->name = info->name;
  library->version = info->version;
  for (const auto& l : libraries_) {
    if (l->name == library->name) {
      spdlog::debug("plugin '{}' in '{}' is shadowed by '{}'", library->name, file.string(),
                    l->file.string());
      return;
    }
  }
  std::vector<std::unique_ptr<Entry>> entries;
  for (std::size_t i = 0; i < info->node_count; ++i) {
    const NodeFactory& f = info->nodes[i];
    auto e = std::make_unique<Entry>();
    e->type.name = f.name;
    e->type.plugin = library->name;
    e->type.plugin_version = library->version;
    e->type.file = file;
    e->factory = f;
    e->library = library;
    if (const NodeType* other = find(f.name)) {
      throw Error(ErrorCode::kPlugin, "node type '" + e->type.name + "' is defined twice: by '" +
                                          other->file.string() + "' (plugin '" + other->plugin +
                                          "') and by '" + file.string() + "' (plugin '" +
                                          library->name + "')");
    }
    for (const auto& mine : entries) {
      if (mine->type.name == e->type.name) {
        throw Error(ErrorCode::kPlugin,
                    "node type '" + e->type.name + "' is defined twice in '" + file.string() + "'");
      }
    }
    try {
      f.describe(e->type.spec);
    } catch (const std::exception& ex) {
      throw Error(ErrorCode::kPlugin, "node type '" + e->type.name + "' in '" + file.string() +
                                          "' failed to describe itself: " + ex.what());
    }
    entries.push_back(std::move(e));
  }
  for (auto& e : entries) entries_.push_back(std::move(e));
  libraries_.push_back(std::move(library));
}

const NodeType* Registry::find(std::string_view name) const {
  for (const auto& e : entries_) {
    if (e->type.name == name) return &e->type;
  }
  return nullptr;
}

std::vector<const NodeType*> Registry::types() const {
  std::vector<const NodeType*> out;
  for (const auto& e : entries_) out.push_back(&e->type);
  std::sort(out.begin(), out.end(), [](auto* a, auto* b) { return a->name < b->name; });
  return out;
}

std::shared_ptr<Node> Registry::create(const NodeType& type) const {
  for (const auto& e : entries_) {
    if (&e->type != &type) continue;
    Node* raw = e->factory.create();
    // The deleter holds the library, so the code of the node's destructor stays loaded.
    std::shared_ptr<Library> pin = e->library;
    return std::shared_ptr<Node>(raw, [pin](Node* n) { delete n; });
  }
  throw Error(ErrorCode::kInternal, "node type '" + type.name + "' is not in this registry");
}

}  // namespace kestrel
