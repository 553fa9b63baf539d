// Mutated graph files never crash the loader: every outcome is a valid graph or a
// kestrel::Error with a message. Deterministic (fixed seed), so a failure reproduces; under
// ASan in CI, so a memory error is caught too.
#include <gtest/gtest.h>

#include <cstdlib>
#include <fstream>
#include <random>
#include <sstream>

#include "../unit/test_util.hpp"

namespace {

std::string read(const std::string& path) {
  std::ifstream in(path);
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// One random edit: flip a byte, delete or duplicate a span, truncate, or splice in a token
// that graph files often get wrong.
std::string mutate(std::string s, std::mt19937& rng) {
  static const char* tokens[] = {"{",
                                 "}",
                                 "[",
                                 "]",
                                 ",",
                                 ":",
                                 "\"",
                                 "null",
                                 "-1",
                                 "1e309",
                                 "\"x.y\"",
                                 "true",
                                 "\"back_edge\": true",
                                 "\"queue\": 0",
                                 "\\u0000"};
  auto pick = [&](std::size_t n) {
    return std::uniform_int_distribution<std::size_t>(0, n - 1)(rng);
  };
  if (s.empty()) return s;
  switch (pick(5)) {
    case 0:
      s[pick(s.size())] = static_cast<char>(pick(256));
      break;
    case 1: {
      std::size_t at = pick(s.size());
      s.erase(at, pick(16) + 1);
      break;
    }
    case 2: {
      std::size_t at = pick(s.size()), len = std::min<std::size_t>(pick(40) + 1, s.size() - at);
      s.insert(at, s.substr(at, len));
      break;
    }
    case 3:
      s.resize(pick(s.size()));
      break;
    default:
      s.insert(pick(s.size()), tokens[pick(std::size(tokens))]);
      break;
  }
  return s;
}

TEST(GraphFuzz, MutatedGraphsLoadOrFailCleanly) {
  const std::string dir = std::string(KESTREL_SOURCE_DIR "/tests/graphs/");
  std::vector<std::string> seeds;
  for (const char* f : {"chain.json", "loop.json", "endless.json", "throwing.json"})
    seeds.push_back(read(dir + f));
  // KESTREL_FUZZ_ITERATIONS (and KESTREL_FUZZ_SEED) run it longer outside the suite.
  const char* n_env = std::getenv("KESTREL_FUZZ_ITERATIONS");
  const char* seed_env = std::getenv("KESTREL_FUZZ_SEED");
  const int iterations = n_env ? std::atoi(n_env) : 3000;
  std::mt19937 rng(seed_env ? static_cast<unsigned>(std::atoi(seed_env)) : 20261213u);
  int valid = 0, refused = 0;
  for (int i = 0; i < iterations; ++i) {
    std::string text = seeds[static_cast<std::size_t>(i) % seeds.size()];
    for (int k = 0; k < 1 + i % 4; ++k) text = mutate(text, rng);
    try {
      auto g = kestrel::parse_graph_text(text, "fuzz.json", dir);
      kestrel::validate(g, *kestrel::test::registry());
      kestrel::to_dot(g, *kestrel::test::registry());
      kestrel::Pipeline::from_decl(g, kestrel::test::registry());  // construct and configure
      ++valid;
    } catch (const kestrel::Error& e) {
      ASSERT_FALSE(std::string(e.what()).empty()) << text;
      ASSERT_NE(std::string(e.what()).find("fuzz.json"), std::string::npos) << e.what();
      ++refused;
    }
    // Anything else escaping (std::out_of_range, nlohmann's type_error, ...) fails the test.
  }
  EXPECT_GT(refused, iterations * 2 / 3);  // most edits break something
  EXPECT_GT(valid, iterations / 300);      // and some keep a valid graph (a changed number, say)
}

// Runs of brackets (up to 100,000 deep), repeated keys and type swaps spliced in anywhere:
// refused with a message naming the file, never a crash or a stack overflow.
TEST(GraphFuzz, DeepAndRepeatedStructuresFailCleanly) {
  const std::string dir = std::string(KESTREL_SOURCE_DIR "/tests/graphs/");
  const std::string base = read(dir + "chain.json");
  std::mt19937 rng(11);
  auto pick = [&](std::size_t n) {
    return std::uniform_int_distribution<std::size_t>(0, n - 1)(rng);
  };
  int deep = 0;
  for (int i = 0; i < 200; ++i) {
    std::string text = base;
    std::size_t at = pick(text.size());
    switch (i % 4) {
      case 0: {  // an open run, closed or not
        std::size_t n = i % 8 == 0 ? 100000 : pick(600) + 1;
        std::string open(n, pick(2) ? '[' : '{');
        text.insert(at, pick(2) ? open + std::string(n, open[0] == '[' ? ']' : '}') : open);
        break;
      }
      case 1:  // a key repeated
        text.insert(at, "\"id\": \"x\", \"id\": \"y\", ");
        break;
      case 2:  // a string member turned into a number or an object
        text.insert(at, pick(2) ? "42" : "{\"a\": [1]}");
        break;
      default:  // nested arrays inside a param value
        text.insert(at, "[" + std::string(pick(400), '[') + "]");
        break;
    }
    try {
      auto g = kestrel::parse_graph_text(text, "fuzz.json", dir);
      kestrel::validate(g, *kestrel::test::registry());
    } catch (const kestrel::Error& e) {
      ASSERT_NE(std::string(e.what()).find("fuzz.json"), std::string::npos) << e.what();
      if (std::string(e.what()).find("nesting deeper than 256 levels") != std::string::npos) ++deep;
    }
  }
  EXPECT_GE(deep, 5);  // runs that land outside a string literal (10 with this seed)
}

TEST(GraphFuzz, MutatedSetOverridesFailCleanly) {
  std::mt19937 rng(7);
  const std::string dir = std::string(KESTREL_SOURCE_DIR "/tests/graphs/");
  std::string base = read(dir + "chain.json");
  for (int i = 0; i < 500; ++i) {
    std::string set = mutate("src.count=12", rng);
    try {
      auto g = kestrel::parse_graph_text(base, "fuzz.json", dir);
      kestrel::apply_sets(g, {set});
      kestrel::validate(g, *kestrel::test::registry());
    } catch (const kestrel::Error& e) {
      ASSERT_FALSE(std::string(e.what()).empty());
    }
  }
}

}  // namespace
