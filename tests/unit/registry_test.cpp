// Plugin loading: search order, the contract read from describe(), and every refusal.
#include <gtest/gtest.h>

#include <kestrel/plugin.hpp>

#include "../../core/src/context_access.hpp"
#include "../plugins/testnodes/test_value.hpp"
#include "test_util.hpp"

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

TEST(Registry, WrongAbiVersionNamesBothVersions) {
  std::string e = load_error({kBad + "/wrong_abi"});
  EXPECT_THAT(
      e, HasSubstr("wrong_abi/wrong_abi.so' was built for Kestrel ABI version " +
                   std::to_string(kestrel::kAbiVersion + 41) +
                   ", but this runner has ABI version " + std::to_string(kestrel::kAbiVersion)));
}

TEST(Registry, SharedObjectThatIsNotAPlugin) {
  EXPECT_THAT(load_error({kBad + "/not_a_plugin"}),
              HasSubstr("not_a_plugin/not_a_plugin.so' is not a Kestrel plugin: it exports no "
                        "'kestrel_plugin' entry"));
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
  node->configure(
      kestrel::Params("x", {{"factor", 3.0}, {"offset", 1}, {"mode", "round"}, {"negate", false},
                            {"delay_us", 0}}));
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
