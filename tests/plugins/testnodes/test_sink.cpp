#include <fstream>
#include <kestrel/plugin.hpp>

namespace {

// Checks that frames arrive in sequence order; a gap is allowed (drops), a step back is not.
class TestSink final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Test sink: consumes frames and fails on a sequence number that goes backwards.\n"
        "  {\"id\": \"out\", \"type\": \"test_sink\", \"inputs\": {\"image\": \"p.image\"}}");
    s.input<kestrel::Image>("image")
        .encodings_from([](const kestrel::Params& p) {
          return p.get<std::vector<std::string>>("encodings");
        })
        .size_from([](const kestrel::Params& p) {
          return std::pair(p.get<int>("width"), p.get<int>("height"));
        });
    s.param<std::filesystem::path>("log", "", "if set, the sequence numbers seen, one a line");
    s.param<nlohmann::json>("encodings", nlohmann::json::array(),
                            "the image encodings it declares it takes; []: any");
    s.param<int>("width", 0, "the frame width it declares it takes; 0: any").range(0, 8192);
    s.param<int>("height", 0, "the frame height it declares it takes; 0: any").range(0, 8192);
  }
  void configure(const kestrel::Params& p) override { log_ = p.get<std::filesystem::path>("log"); }
  void stop() override {
    if (log_.empty()) return;
    std::ofstream out(log_);
    for (auto s : seen_seqs_) out << s << "\n";
    if (!out) throw kestrel::Error(kestrel::ErrorCode::kIo, "cannot write " + log_.string());
  }
  void process(kestrel::Context& ctx) override {
    std::uint64_t seq = ctx.header().seq;
    if (seen_ && seq <= last_) {
      throw kestrel::Error(
          kestrel::ErrorCode::kNode,
          "sequence went from " + std::to_string(last_) + " to " + std::to_string(seq));
    }
    seen_ = true;
    last_ = seq;
    if (!log_.empty()) seen_seqs_.push_back(seq);
  }

 private:
  bool seen_ = false;
  std::uint64_t last_ = 0;
  std::filesystem::path log_;
  std::vector<std::uint64_t> seen_seqs_;
};

}  // namespace

KESTREL_NODE(TestSink, "test_sink");
