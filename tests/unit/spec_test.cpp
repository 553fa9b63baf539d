// Param declarations and their checks, the histogram, and the Context port rules.
#include <gmock/gmock.h>

#include <kestrel/graph.hpp>
#include <kestrel/plugin.hpp>
#include <kestrel/stats.hpp>

#include "../../core/src/context_access.hpp"

using nlohmann::json;

namespace {

kestrel::Spec sample_spec() {
  kestrel::Spec s;
  s.doc("sample");
  s.input<kestrel::Image>("image");
  s.output<kestrel::Image>("image");
  s.output<kestrel::Rois>("rois");
  s.param<int>("low", 0, "lowest level").range(0, 255);
  s.param<double>("gain", 1.5, "gain").range(0.0, 10.0);
  s.param("path", "circle", "trajectory").choices({"circle", "line"});
  s.param<std::vector<double>>("weights", {0.5, 0.5}, "weights").range(0, 1);
  return s;
}

TEST(ParamSpec, IntegerRange) {
  auto s = sample_spec();
  const auto* low = s.find_param("low");
  ASSERT_NE(low, nullptr);
  EXPECT_EQ(low->check(json(12)), "");
  EXPECT_EQ(low->check(json(300)), "an integer in [0, 255]");
  EXPECT_EQ(low->check(json(2.5)), "an integer in [0, 255]");
  EXPECT_EQ(low->check(json("12")), "an integer in [0, 255]");
  EXPECT_EQ(low->default_value, json(0));
}

TEST(ParamSpec, NumberChoicesAndLists) {
  auto s = sample_spec();
  EXPECT_EQ(s.find_param("gain")->check(json(3)), "");  // an integer is a number
  EXPECT_EQ(s.find_param("gain")->check(json(10.5)), "a number in [0, 10]");
  EXPECT_EQ(s.find_param("path")->check(json("line")), "");
  EXPECT_EQ(s.find_param("path")->check(json("spiral")), "a string, one of \"circle\", \"line\"");
  EXPECT_EQ(s.find_param("weights")->check(json({0.1, 0.9})), "");
  EXPECT_EQ(s.find_param("weights")->check(json({0.1, 1.9})), "an array of numbers each in [0, 1]");
  EXPECT_EQ(s.find_param("weights")->default_value, json({0.5, 0.5}));
}

TEST(ParamSpec, IntegerBoundsPrintAsIntegers) {
  kestrel::Spec s;
  s.param<std::int64_t>("seed", 1, "seed").range(0, 1e15);
  s.param<double>("gain", 0.5, "gain").range(0.001, 2.5);
  EXPECT_EQ(s.find_param("seed")->check(json(-1)), "an integer in [0, 1000000000000000]");
  EXPECT_EQ(s.find_param("gain")->check(json(3)), "a number in [0.001, 2.5]");
}

TEST(ParamSpec, RequiredAndPathKinds) {
  kestrel::Spec s;
  s.param<std::filesystem::path>("model", {}, "model").existing_file().required();
  s.param<std::filesystem::path>("data", {}, "data").existing_dir();
  s.param<std::filesystem::path>("out", {}, "out");
  const auto* model = s.find_param("model");
  EXPECT_TRUE(model->is_required);
  EXPECT_EQ(model->path_kind, kestrel::PathKind::kFile);
  EXPECT_EQ(model->expectation(), "a path to an existing file");
  EXPECT_EQ(s.find_param("data")->path_kind, kestrel::PathKind::kDir);
  EXPECT_FALSE(s.find_param("data")->is_required);
  EXPECT_EQ(s.find_param("out")->path_kind, kestrel::PathKind::kAny);
  EXPECT_NO_THROW(s.check_declarations());
}

// Checked once describe() is done, so the order of range/choices/required does not matter.
TEST(Spec, DefaultsAreCheckedAgainstTheirOwnDeclaration) {
  auto refused = [](void (*declare)(kestrel::Spec&)) -> std::string {
    kestrel::Spec s;
    declare(s);
    try {
      s.check_declarations();
    } catch (const kestrel::Error& e) {
      EXPECT_EQ(e.code(), kestrel::ErrorCode::kInternal);
      return e.what();
    }
    return "";
  };
  EXPECT_EQ(refused([](kestrel::Spec& s) { s.param<int>("low", 300, "low").range(0, 255); }),
            "param 'low': the default 300 is not an integer in [0, 255]");
  EXPECT_EQ(refused([](kestrel::Spec& s) {
              s.param("mode", "fast", "m").choices({"a", "b"});
            }),
            "param 'mode': the default \"fast\" is not a string, one of \"a\", \"b\"");
  EXPECT_EQ(refused([](kestrel::Spec& s) {
              s.param<std::vector<double>>("w", {0.5, 2}, "w").range(0, 1);
            }),
            "param 'w': the default [0.5,2.0] is not an array of numbers each in [0, 1]");
  EXPECT_EQ(refused([](kestrel::Spec& s) { s.param<int>("n", 0, "n").range(1, 9).required(); }),
            "");  // a required param's default is never used
  EXPECT_EQ(refused([](kestrel::Spec& s) { s.param<double>("max_fps", 1, "fps"); }),
            "param 'max_fps': the name is the node key of the same name (--set NODE.max_fps "
            "sets that); choose another");
  EXPECT_EQ(refused([](kestrel::Spec& s) { s.param<int>("n", 0, "n").existing_file(); }),
            "param 'n': existing_file() and existing_dir() apply to path params only");
  EXPECT_NO_THROW(sample_spec().check_declarations());
}

TEST(Spec, DuplicateDeclarationsAreRefused) {
  kestrel::Spec s;
  s.param<int>("x", 1, "x");
  EXPECT_THROW(s.param<int>("x", 2, "again"), kestrel::Error);
  s.input<kestrel::Image>("image");
  EXPECT_THROW(s.input<kestrel::Image>("image"), kestrel::Error);
}

TEST(Spec, RulesAreComparisonsOfNumberParams) {
  kestrel::Spec s;
  s.param<int>("low", 0, "low").range(0, 255);
  s.param<int>("high", 90, "high").range(0, 255);
  s.param("name", "a", "a string");
  s.rule("low<=high");
  s.rule("high != 0");
  ASSERT_EQ(s.rules().size(), 2u);
  EXPECT_EQ(s.rules()[0].text, "low <= high");
  EXPECT_EQ(s.rules()[0].params, (std::vector<std::string>{"low", "high"}));
  EXPECT_EQ(s.rules()[1].params, (std::vector<std::string>{"high"}));
  EXPECT_NO_THROW(s.check_declarations());
  kestrel::Params ok("n", json{{"low", 3}, {"high", 90}, {"name", "a"}});
  kestrel::Params bad("n", json{{"low", 91}, {"high", 90}, {"name", "a"}});
  EXPECT_TRUE(s.rules()[0].holds(ok));
  EXPECT_FALSE(s.rules()[0].holds(bad));
  EXPECT_EQ(kestrel::rule_problem(s.rules()[0], bad.json()),
            "breaks rule 'low <= high': low is 91, high is 90");
  EXPECT_EQ(kestrel::rule_problem(s.rules()[0], ok.json()), "");

  auto declared = [](auto add) {
    kestrel::Spec t;
    t.param<int>("low", 0, "low");
    t.param("name", "a", "a string");
    try {
      add(t);
      t.check_declarations();
    } catch (const kestrel::Error& e) {
      return std::string(e.what());
    }
    return std::string();
  };
  EXPECT_EQ(declared([](kestrel::Spec& t) { t.rule("low"); }),
            "rule 'low': expected a comparison of two operands with <, <=, >, >=, == or !=");
  EXPECT_EQ(declared([](kestrel::Spec& t) { t.rule("low <="); }),
            "rule 'low <=': an operand is missing");
  EXPECT_EQ(declared([](kestrel::Spec& t) { t.rule("1 < 2"); }), "rule '1 < 2' names no param");
  EXPECT_EQ(declared([](kestrel::Spec& t) { t.rule("low < hihg"); }),
            "rule 'low < hihg': no param 'hihg'");
  EXPECT_EQ(declared([](kestrel::Spec& t) { t.rule("low < name"); }),
            "rule 'low < name': param 'name' is string, not a number");
  EXPECT_EQ(declared([](kestrel::Spec& t) { t.rule("low < a-b"); }),
            "rule 'low < a-b': 'a-b' is neither a param name nor a number");
  // A predicate says what no comparison can.
  EXPECT_EQ(declared([](kestrel::Spec& t) {
              t.rule("name is not empty", {"name"},
                     [](const kestrel::Params& p) { return !p.get<std::string>("name").empty(); });
            }),
            "");
}

TEST(Spec, CapsAsDeclared) {
  kestrel::Spec s;
  s.input<kestrel::Image>("image").encodings({"mono8", "bgr8"});
  s.output<kestrel::Image>("mask").follows("image").encodings({"mono8"});
  s.output<kestrel::Image>("thumb").size_from([](const kestrel::Params& p) {
    return std::pair(p.get<int>("w"), p.get<int>("w") / 2);
  });
  s.param<int>("w", 64, "width");
  EXPECT_NO_THROW(s.check_declarations());
  kestrel::Params p("n", json{{"w", 64}});
  kestrel::Caps in = s.inputs()[0].caps(p);
  EXPECT_EQ(in.encodings, (std::vector<std::string>{"mono8", "bgr8"}));
  EXPECT_EQ(in.width, 0);
  kestrel::Caps mask = s.outputs()[0].caps(p);
  EXPECT_EQ(mask.encodings, (std::vector<std::string>{"mono8"}));
  EXPECT_EQ(s.outputs()[0].follows_input, "image");
  kestrel::Caps thumb = s.outputs()[1].caps(p);
  EXPECT_EQ(thumb.width, 64);
  EXPECT_EQ(thumb.height, 32);
  EXPECT_TRUE(thumb.encodings.empty());
  EXPECT_TRUE(s.outputs()[1].declares_caps());
  kestrel::Spec u;
  u.input<kestrel::Image>("image");
  u.output<kestrel::Image>("image").follows("imgae");
  EXPECT_FALSE(u.inputs()[0].declares_caps());
  try {
    u.check_declarations();
    ADD_FAILURE() << "follows() of an undeclared input was accepted";
  } catch (const kestrel::Error& e) {
    EXPECT_STREQ(e.what(), "output 'image' follows input 'imgae', which is not declared");
  }
}

TEST(Params, GetTypedAndUnknown) {
  kestrel::Params p("slice", json{{"low", 7}, {"gain", 2.5}, {"out", "/tmp/x"}});
  EXPECT_EQ(p.get<int>("low"), 7);
  EXPECT_DOUBLE_EQ(p.get<double>("gain"), 2.5);
  EXPECT_EQ(p.get<std::filesystem::path>("out"), std::filesystem::path("/tmp/x"));
  try {
    p.get<int>("high");
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_EQ(std::string(e.what()), "node 'slice': no param 'high' is declared");
    EXPECT_EQ(e.code(), kestrel::ErrorCode::kParam);
  }
}

TEST(Histogram, QuantilesWithinBucketError) {
  kestrel::Histogram h;
  for (std::uint64_t v = 1; v <= 10000; ++v) h.record(v * 100);  // 100 ns .. 1 ms
  EXPECT_EQ(h.count(), 10000u);
  EXPECT_EQ(h.max(), 1000000u);
  EXPECT_NEAR(h.quantile(0.5), 500000, 500000 * 0.125);
  EXPECT_NEAR(h.quantile(0.99), 990000, 990000 * 0.125);
  EXPECT_NEAR(h.mean(), 500050, 1);
  kestrel::Histogram small;
  small.record(3);
  EXPECT_LE(small.quantile(0.5), 3.0);
  EXPECT_GE(small.quantile(0.5), 3.0);
}

TEST(Context, PortsAreCheckedByNameAndType) {
  auto spec = sample_spec();
  kestrel::Context ctx("slice", spec);
  using Access = kestrel::detail::ContextAccess;
  auto img = std::make_shared<const kestrel::Image>();
  Access::begin(ctx, kestrel::PacketHeader{5, 1234});
  Access::input(ctx, 0) = kestrel::Packet{{5, 1234}, img, kestrel::intern_type_name("image")};
  EXPECT_EQ(ctx.input<kestrel::Image>("image").get(), img.get());
  try {
    ctx.input<kestrel::Image>("imgae");
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "node 'slice': no input port 'imgae' (did you mean 'image'?); inputs: image");
  }
  try {
    ctx.emit("roi", kestrel::Rois{});
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "node 'slice': no output port 'roi' (did you mean 'rois'?); outputs: image, rois");
  }
  try {
    ctx.input<kestrel::Rois>("image");
    FAIL() << "no throw";
  } catch (const kestrel::Error& e) {
    EXPECT_EQ(std::string(e.what()),
              "node 'slice': input port 'image' carries another type than 'rois'");
  }
  EXPECT_THROW(ctx.forward("image", "rois"), kestrel::Error);  // image -> rois: type differs
  ctx.forward("image", "image");
  ctx.emit("rois", kestrel::Rois{{cv::Rect(1, 2, 3, 4)}, cv::Size(10, 10)});
  auto& out = Access::emitted(ctx);
  ASSERT_EQ(out.size(), 2u);
  EXPECT_EQ(out[0].first, 0u);
  EXPECT_EQ(out[0].second.payload.get(), img.get());  // forwarded, not copied
  EXPECT_EQ(out[0].second.header.seq, 5u);
  EXPECT_EQ(out[1].first, 1u);
  EXPECT_EQ(out[1].second.header.capture_ns, 1234);
  EXPECT_EQ(out[1].second.as<kestrel::Rois>()->boxes[0], cv::Rect(1, 2, 3, 4));
  EXPECT_EQ(out[1].second.as<kestrel::Image>(), nullptr);
}

// Port names are compared eight and four bytes at a time: every length from 1 to 17, and a
// name that differs from a port in any single byte, must still be told apart.
TEST(Context, PortNamesOfEveryLengthAreFoundExactly) {
  const std::string all = "abcdefghijklmnopq";
  kestrel::Spec spec;
  spec.doc("ports");
  for (std::size_t n = 1; n <= all.size(); ++n) spec.input<kestrel::Image>(all.substr(0, n));
  kestrel::Context ctx("ports", spec);
  using Access = kestrel::detail::ContextAccess;
  auto img = std::make_shared<const kestrel::Image>();
  for (std::size_t n = 1; n <= all.size(); ++n) {
    std::string name = all.substr(0, n);
    Access::input(ctx, n - 1) = kestrel::Packet{{n, 0}, img, kestrel::intern_type_name("image")};
    EXPECT_EQ(ctx.packet(name).header.seq, n) << name;  // found at its own index
    for (std::size_t i = 0; i < n; ++i) {
      std::string near = name;
      near[i] = 'X';
      try {
        ctx.has(near);
        FAIL() << near << " matched a port";
      } catch (const kestrel::Error& e) {
        EXPECT_THAT(std::string(e.what()),
                    testing::StartsWith("node 'ports': no input port '" + near + "'"));
      }
    }
  }
}

// The type check remembers the address of a type name it has matched; another type, asked for
// after that, is still refused.
TEST(Context, TypeChecksStayExactAfterTheFirstMatch) {
  auto spec = sample_spec();
  kestrel::Context ctx("slice", spec);
  using Access = kestrel::detail::ContextAccess;
  Access::input(ctx, 0) = kestrel::Packet{
      {1, 0}, std::make_shared<const kestrel::Image>(), kestrel::intern_type_name("image")};
  for (int round = 0; round < 2; ++round) {
    EXPECT_NE(ctx.input<kestrel::Image>("image"), nullptr);
    EXPECT_THROW(ctx.input<kestrel::Rois>("image"), kestrel::Error);
    ctx.emit("rois", kestrel::Rois{});
    EXPECT_THROW(ctx.emit("rois", kestrel::Image{}), kestrel::Error);
  }
  EXPECT_EQ(Access::emitted(ctx).size(), 2u);
}

}  // namespace
