#include <kestrel/plugin.hpp>
#include <string>

namespace {

// Logs one line at every level per call, and a line in configure, start and stop, so that
// tests can see which of a node's lines its level lets through.
class TestLog final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test logging node: forwards the frame; logs \"configure\" (debug), \"start\" and\n"
        "\"stop\" (info) and, per call, \"<level> seq N\" at each level, trace to error.\n"
        "  {\"id\": \"log\", \"type\": \"test_log\", \"inputs\": {\"image\": \"src.image\"},\n"
        "   \"log_level\": \"debug\"}");
    s.input<kestrel::Image>("image");
    s.output<kestrel::Image>("image");
  }
  void configure(const kestrel::Params& p) override { p.log().debug("configure"); }
  void start() override { context().log().info("start"); }
  void process(kestrel::Context& ctx) override {
    const std::string seq = " seq " + std::to_string(ctx.header().seq);
    const kestrel::NodeLog& log = ctx.log();
    log.trace("trace" + seq);
    log.debug("debug" + seq);
    log.info("info" + seq);
    log.warn("warn" + seq);
    log.error("error" + seq);
    ctx.forward("image", "image");
  }
  void stop() override { context().log().info("stop"); }
};

}  // namespace

KESTREL_NODE(TestLog, "test_log");
