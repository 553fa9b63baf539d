// Plugin loading: search order, the contract read from describe(), and every refusal.
#include <elf.h>
#include <gtest/gtest.h>

#include <cstddef>
#include <fstream>
#include <kestrel/plugin.hpp>

#include "../../core/src/context_access.hpp"
#include "../plugins/testnodes/test_value.hpp"
#include "test_util.hpp"

namespace fs = std::filesystem;
using testing::HasSubstr;

namespace {

const std::string kBad = KESTREL_BAD_PLUGIN_DIR;

std::string load_error(const std::vector<std::string>& dirs) {
  kestrel::Registry r;
  try {
    r.load(kestrel::Registry::search_dirs(dirs));
  } catch (const kestrel::Error& e) {
    EXPECT_EQ(e.code(), kestrel::ErrorCode::kPlugin);
    return e.what();
  }
  return "";
}

TEST(Registry, FindsTestNodesBesideCoreLibrary) {
  auto r = kestrel::test::registry();
  const kestrel::NodeType* t = r->find("test_counter");
  ASSERT_NE(t, nullptr);
  EXPECT_EQ(t->plugin, "kestrel_testnodes");
  EXPECT_EQ(t->file.filename(), "kestrel_testnodes.so");
  ASSERT_EQ(t->spec.outputs().size(), 2u);
  EXPECT_EQ(t->spec.outputs()[1].type, "test.value");
  EXPECT_TRUE(t->spec.inputs()[0].is_optional);
  EXPECT_TRUE(t->spec.inputs()[0].sync_latest);
  const kestrel::ParamSpec* count = t->spec.find_param("count");
  ASSERT_NE(count, nullptr);
  EXPECT_EQ(count->default_value, 10);
  EXPECT_EQ(*count->max, 1e12);
  EXPECT_EQ(r->find("no_such_node"), nullptr);
  std::vector<std::string> names;
  for (const auto* nt : r->types()) names.push_back(nt->name);
  EXPECT_TRUE(std::is_sorted(names.begin(), names.end()));
}

TEST(Registry, MissingPluginDirectoryIsAnError) {
  EXPECT_THAT(load_error({"/nonexistent/plugins"}),
              HasSubstr("plugin directory '/nonexistent/plugins' (from --plugin-path) does not "
                        "exist or is not a folder"));
}

// What load() refused, one "FILE: REASON" line each.
std::string refusals(const std::vector<std::string>& dirs) {
  kestrel::Registry r;
  r.load(kestrel::Registry::search_dirs(dirs));
  std::string s;
  for (const auto& f : r.failures()) s += f.file.string() + ": " + f.reason + "\n";
  return s;
}

TEST(Registry, WrongAbiVersionNamesBothVersions) {
  std::string e = refusals({kBad + "/wrong_abi"});
  EXPECT_THAT(
      e, HasSubstr("wrong_abi/wrong_abi.so: built for Kestrel ABI version " +
                   std::to_string(kestrel::kAbiVersion + 41) +
                   ", but this runner has ABI version " + std::to_string(kestrel::kAbiVersion)));
  kestrel::Registry r;
  try {
    r.load_file(kBad + "/wrong_abi/wrong_abi.so");
    ADD_FAILURE() << "load_file of a plugin of another ABI did not throw";
  } catch (const kestrel::Error& ex) {
    EXPECT_EQ(ex.code(), kestrel::ErrorCode::kPlugin);
    EXPECT_THAT(ex.what(), HasSubstr("wrong_abi.so' not loaded: built for Kestrel ABI version"));
  }
}

TEST(Registry, SharedObjectThatIsNotAPlugin) {
  EXPECT_THAT(refusals({kBad + "/not_a_plugin"}),
              HasSubstr("not_a_plugin/not_a_plugin.so: not a Kestrel plugin: it exports no "
                        "'kestrel_plugin' entry"));
}

// One bad file costs only its own node types: every other plugin still loads.
TEST(Registry, ABadPluginLeavesTheOthersLoaded) {
  kestrel::Registry r;
  r.load(kestrel::Registry::search_dirs({kBad + "/wrong_abi", kBad + "/no_nodes"}));
  ASSERT_EQ(r.failures().size(), 2u);
  EXPECT_NE(r.find("test_counter"), nullptr);
  EXPECT_NE(r.find("grayscale"), nullptr);
  EXPECT_THAT(r.failures()[1].reason,
              HasSubstr("plugin 'no_nodes' defines no node types (is KESTREL_NODE missing?)"));
}

// A graph that needs a type no loaded plugin has names the plugins that were refused.
TEST(Registry, UnknownTypeErrorNamesThePluginsThatFailed) {
  auto r = std::make_shared<kestrel::Registry>();
  r->load(kestrel::Registry::search_dirs({kBad + "/wrong_abi"}));
  kestrel::GraphDecl g =
      kestrel::test::parse(R"({"nodes": [{"id": "a", "type": "wrong_abi_node"}]})");
  try {
    kestrel::validate(g, *r);
    ADD_FAILURE() << "an unknown type validated";
  } catch (const kestrel::Error& e) {
    EXPECT_THAT(e.what(), HasSubstr("/nodes/0/type"));
    EXPECT_THAT(e.what(), HasSubstr("unknown node type 'wrong_abi_node'"));
    EXPECT_THAT(e.what(), HasSubstr("plugins that failed to load: '" + kBad +
                                    "/wrong_abi/wrong_abi.so' (built for Kestrel ABI version"));
  }
}

// A shared object cut short (a copy interrupted, a full disk) would be mapped past its end
// and die of SIGBUS inside dlopen; its own headers show it is short.
TEST(Registry, TruncatedPluginIsRefusedBeforeItIsMapped) {
  auto dir = kestrel::test::scratch_dir("truncated_plugin");
  const auto whole = kestrel::test::registry()->find("test_counter")->file;
  const auto size = fs::file_size(whole);
  for (std::uintmax_t keep : {size / 2, size - 1, std::uintmax_t(40), std::uintmax_t(3)}) {
    fs::path cut = dir / "cut.so";
    fs::copy_file(whole, cut, fs::copy_options::overwrite_existing);
    fs::resize_file(cut, keep);
    std::string e = refusals({dir.string()});
    EXPECT_THAT(e, HasSubstr(cut.string() + ": ")) << keep;
    EXPECT_THAT(e, testing::AnyOf(HasSubstr("(truncated?)"), HasSubstr("not an ELF file"))) << keep;
  }
  // Without its section headers (stripped, or the table's offset zeroed), the program
  // headers alone show that the segments run past the end: 16 KB is inside the code.
  fs::path cut = dir / "cut.so";
  fs::copy_file(whole, cut, fs::copy_options::overwrite_existing);
  fs::resize_file(cut, 16384);
  {
    std::fstream f(cut, std::ios::in | std::ios::out | std::ios::binary);
    const std::uint64_t no_sections = 0;
    f.seekp(offsetof(Elf64_Ehdr, e_shoff));
    f.write(reinterpret_cast<const char*>(&no_sections), sizeof no_sections);
  }
  EXPECT_THAT(refusals({dir.string()}), testing::ContainsRegex("segment [0-9]+ ends at"));
  // The runner itself: every command still works and says what it skipped.
  auto c = kestrel::test::run_command(std::string(KESTREL_RUNNER) + " plugins --plugin-path " +
                                      dir.string());
  EXPECT_EQ(c.status, 0) << c.out;
  EXPECT_THAT(c.out, HasSubstr("plugin '" + (dir / "cut.so").string() + "' not loaded: "));
  EXPECT_THAT(c.out, HasSubstr("test_pattern"));
  fs::remove_all(dir);
}

// dlopen's own reason, not the errno text Boost.DLL appends ("Bad file descriptor").
TEST(Registry, UnloadableFileSaysWhatTheLoaderSaid) {
  auto dir = kestrel::test::scratch_dir("unloadable_plugin");
  fs::copy_file("/bin/true", dir / "exe.so");  // a position-independent executable
  std::string e = refusals({dir.string()});
  EXPECT_THAT(e, HasSubstr((dir / "exe.so").string() + ": cannot load it: "));
  EXPECT_THAT(e, testing::Not(HasSubstr("Bad file descriptor")));
  fs::remove_all(dir);
}

TEST(Registry, DuplicateNodeTypeNamesBothFiles) {
  // The duplicate comes first on the search path, the test plugin after it.
  std::string e = load_error({kBad + "/duplicate_node"});
  EXPECT_THAT(e, HasSubstr("node type 'test_pass' is defined twice: by '"));
  EXPECT_THAT(e, HasSubstr("duplicate_node/duplicate_node.so' (plugin 'duplicate_node') and by '"));
  EXPECT_THAT(e, HasSubstr("kestrel_testnodes.so' (plugin 'kestrel_testnodes')"));
}

TEST(Registry, EnvironmentPathIsSearched) {
  setenv("KESTREL_PLUGIN_PATH", "/nonexistent/from-env", 1);
  std::string e = load_error({});
  unsetenv("KESTREL_PLUGIN_PATH");
  EXPECT_THAT(e, HasSubstr("'/nonexistent/from-env' (from KESTREL_PLUGIN_PATH) does not exist"));
}

TEST(Registry, NodesKeepTheirLibraryLoaded) {
  std::shared_ptr<kestrel::Node> node;
  {
    kestrel::Registry r;
    r.load(kestrel::Registry::search_dirs({}));
    node = r.create(*r.find("test_scale"));
  }  // the registry is gone; the node's deleter still holds its library
  using Access = kestrel::detail::ContextAccess;
  kestrel::Spec spec = kestrel::test::registry()->find("test_scale")->spec;
  node->configure(kestrel::Params(
      "x",
      {{"factor", 3.0}, {"offset", 1}, {"mode", "round"}, {"negate", false}, {"delay_us", 0},
       {"min", -100}, {"max", 100}}));
  kestrel::Context ctx("x", spec);
  Access::input(ctx, 0) =
      kestrel::Packet{{0, 0},
                      std::make_shared<const kestrel_test::Value>(kestrel_test::Value{4}),
                      kestrel::intern_type_name("test.value")};
  node->process(ctx);
  ASSERT_EQ(Access::emitted(ctx).size(), 1u);
  EXPECT_EQ(Access::emitted(ctx)[0].second.as<kestrel_test::Value>()->v, 13);
  node.reset();  // its destructor is code of the library, still mapped
}

}  // namespace
