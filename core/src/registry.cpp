#include "kestrel/registry.hpp"

#include <dlfcn.h>
#include <elf.h>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <boost/dll/runtime_symbol_info.hpp>
#include <boost/dll/shared_library.hpp>
#include <cstdlib>
#include <cstring>
#include <fstream>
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

// What makes `file` unfit for dlopen, or "". The loader maps segments without checking that
// the file holds them: a truncated shared object then dies of SIGBUS when a page past the
// end is touched. So the ELF header, the program headers and every segment they name, and
// the section header table (the last thing in a linked object) must lie inside the file.
std::string elf_problem(const fs::path& file) {
  std::error_code ec;
  const std::uintmax_t size = fs::file_size(file, ec);
  if (ec) return "cannot read its size: " + ec.message();
  std::ifstream in(file, std::ios::binary);
  if (!in) return std::string("cannot open it: ") + std::strerror(errno);
  auto read_at = [&](std::uint64_t offset, void* out, std::size_t n) {
    in.seekg(static_cast<std::streamoff>(offset));
    return bool(in.read(static_cast<char*>(out), static_cast<std::streamsize>(n)));
  };
  const std::string of_size = " bytes, the file has " + std::to_string(size) + " (truncated?)";
  unsigned char ident[EI_NIDENT];
  if (size < EI_NIDENT || !read_at(0, ident, EI_NIDENT)) {
    return "not an ELF file: " + std::to_string(size) + " bytes";
  }
  if (std::memcmp(ident, ELFMAG, SELFMAG) != 0) return "not an ELF file (no ELF magic number)";
  if (ident[EI_CLASS] != ELFCLASS64 || sizeof(void*) != 8) {
    return "not a 64-bit ELF object (this runner is 64-bit)";
  }
  Elf64_Ehdr eh;
  if (size < sizeof eh || !read_at(0, &eh, sizeof eh)) {
    return "the ELF header needs " + std::to_string(sizeof eh) + of_size;
  }
  if (eh.e_type != ET_DYN)
    return "not a shared object (ELF type " + std::to_string(eh.e_type) + ")";
#if defined(__x86_64__)
  constexpr unsigned kMachine = EM_X86_64;
#elif defined(__aarch64__)
  constexpr unsigned kMachine = EM_AARCH64;
#else
  constexpr unsigned kMachine = 0;  // not checked
#endif
  if (kMachine && eh.e_machine != kMachine) {
    return "built for another processor (ELF machine " + std::to_string(eh.e_machine) +
           ", this runner's is " + std::to_string(kMachine) + ")";
  }
  if (eh.e_phentsize != sizeof(Elf64_Phdr) || eh.e_phnum == 0) {
    return "corrupt ELF header (no program headers)";
  }
  const std::uint64_t ph_end = eh.e_phoff + std::uint64_t(eh.e_phnum) * sizeof(Elf64_Phdr);
  if (eh.e_phoff > size || ph_end > size) {
    return "its program headers end at " + std::to_string(ph_end) + of_size;
  }
  for (unsigned i = 0; i < eh.e_phnum; ++i) {
    Elf64_Phdr ph;
    if (!read_at(eh.e_phoff + std::uint64_t(i) * sizeof ph, &ph, sizeof ph)) {
      return "cannot read program header " + std::to_string(i);
    }
    const std::uint64_t end = ph.p_offset + ph.p_filesz;
    if (ph.p_filesz && (ph.p_offset > size || end > size || end < ph.p_offset)) {
      return "segment " + std::to_string(i) + " ends at " + std::to_string(end) + of_size;
    }
  }
  if (eh.e_shoff != 0) {
    const std::uint64_t sh_end = eh.e_shoff + std::uint64_t(eh.e_shnum) * eh.e_shentsize;
    if (eh.e_shoff > size || sh_end > size) {
      return "its section headers end at " + std::to_string(sh_end) + of_size;
    }
  }
  return "";
}

// dlerror()'s text for loading `file`: Boost.DLL's exception appends errno's text to it,
// which is unrelated by then ("Bad file descriptor").
std::string dlopen_error(const fs::path& file, int mode) {
  void* h = ::dlopen(file.c_str(), mode);
  if (h) {
    ::dlclose(h);
    return "";
  }
  const char* e = ::dlerror();
  return e ? e : "dlopen failed";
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
    for (const auto& f : files) {
      // A file that cannot be a plugin costs only the node types it would have defined: the
      // graph that needs one of them says so (see failures()).
      if (std::string why = try_load(f); !why.empty()) {
        spdlog::warn("plugin '{}' not loaded: {}", f.string(), why);
        failures_.push_back({f, why});
      }
    }
  }
}

void Registry::load_file(const fs::path& file) {
  if (std::string why = try_load(file); !why.empty()) {
    throw Error(ErrorCode::kPlugin, "plugin '" + file.string() + "' not loaded: " + why);
  }
}

std::string Registry::failures_note() const {
  if (failures_.empty()) return "";
  std::string s = "; plugins that failed to load:";
  for (const auto& f : failures_) s += " '" + f.file.string() + "' (" + f.reason + ");";
  s.pop_back();
  return s;
}

std::string Registry::try_load(const fs::path& file) {
  if (std::string why = elf_problem(file); !why.empty()) return why;
  auto library = std::make_shared<Library>();
  library->file = file;
  // RTLD_NODELETE keeps the code mapped even after the last handle goes: payload deleters
  // and type names of packets a user kept past the graph still point into it.
  const int mode = RTLD_LAZY | RTLD_LOCAL | RTLD_NODELETE;
  boost::dll::fs::error_code ec;
  library->lib.load(boost::dll::fs::path(file), static_cast<boost::dll::load_mode::type>(mode), ec);
  if (ec || !library->lib.is_loaded()) {
    std::string why = dlopen_error(file, mode);
    return "cannot load it: " + (why.empty() ? ec.message() : why);
  }
  if (!library->lib.has(kPluginAlias)) {
    return std::string("not a Kestrel plugin: it exports no '") + kPluginAlias +
           "' entry (see KESTREL_PLUGIN)";
  }
  const PluginInfo* info = library->lib.get_alias<const PluginInfo*()>(kPluginAlias)();
  if (info == nullptr) return "it returned no plugin record";
  if (info->abi_version != kAbiVersion) {
    return "built for Kestrel ABI version " + std::to_string(info->abi_version) +
           ", but this runner has ABI version " + std::to_string(kAbiVersion) +
           "; rebuild the plugin against this SDK";
  }
  if (info->magic != kPluginMagic) return "corrupt plugin record";
  library->name = info->name;
  library->version = info->version;
  for (const auto& l : libraries_) {
    if (l->name == library->name) {
      spdlog::debug("plugin '{}' in '{}' is shadowed by '{}'", library->name, file.string(),
                    l->file.string());
      return "";
    }
  }
  if (info->node_count == 0) {
    return "plugin '" + library->name + "' defines no node types (is KESTREL_NODE missing?)";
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
      e->type.spec.check_declarations();  // a default outside its own range, say
    } catch (const std::exception& ex) {
      return "node type '" + e->type.name + "' failed to describe itself: " + ex.what();
    }
    entries.push_back(std::move(e));
  }
  for (auto& e : entries) entries_.push_back(std::move(e));
  libraries_.push_back(std::move(library));
  return "";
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
