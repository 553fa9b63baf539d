#include <cmath>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/grid.hpp>
#include <stdexcept>
#include <vector>

namespace {

// The windows of the last frame size a context saw: computed again only when it changes.
struct Layout {
  cv::Size size;
  std::vector<kestrel::vision::GridWindow> windows;
};

// AR.Drone paper, "Grid Check" (Figure 12): instead of sliding a window over the whole
// 176x144 frame, check 19 windows of 70x70 in levels 0-2 from the centre outward.
class GridCheck final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Grid check: the windows to classify, in check order (centre first, then ring by\n"
        "ring). Centres on a hexagonal lattice stretched to the frame, 1 + 6 + 12 = 19 windows\n"
        "for levels 2; for 176x144 and 70x70 the windows' top-left corners are\n"
        "  level 0: (53,37)\n"
        "  level 1: (80,37) (66,19) (40,19) (27,37) (40,56) (66,56)\n"
        "  level 2: (106,37) (93,19) (80,0) (53,0) (27,0) (13,19) (0,37) (13,56) (27,74)\n"
        "           (53,74) (80,74) (93,56)\n"
        "(kestrel/vision/grid.hpp). Early exit: with early_exit > 0 and `detections` wired\n"
        "over a back edge from the classifier, a frame whose previous frame had a target\n"
        "(first detection) scoring >= early_exit checks only the levels up to the level of\n"
        "the window nearest that target: a cap held at the centre costs 1 window, not 19.\n"
        "  {\"id\": \"grid\", \"type\": \"grid_check\", \"inputs\": {\"image\": \"slice.mask\"},\n"
        "   \"params\": {\"window\": 70, \"levels\": 2}}");
    s.input<kestrel::Image>("image").doc("the frame, any encoding (only its size is used)");
    s.input<kestrel::Detections>("detections")
        .optional()
        .doc("the previous frame's detections, over a back edge, for early exit");
    s.output<kestrel::Rois>("rois").doc("windows in check order");
    s.param<int>("window", 70, "window side, pixels").range(4, 4096);
    s.param<int>("levels", 2, "rings around the centre window").range(0, 8);
    s.param<double>("early_exit", 0.0, "target score that skips the outer levels; 0: off")
        .range(0, 1)
        .live();
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override {
    window_ = p.get<int>("window");
    levels_ = p.get<int>("levels");
    early_exit_ = p.get<double>("early_exit");
  }
  void process(kestrel::Context& ctx) override {
    auto frame = ctx.input<kestrel::Image>("image");
    cv::Size size = frame->mat.size();
    Layout& layout = ctx.scratch<Layout>();
    if (size != layout.size) {
      try {
        layout.windows = kestrel::vision::grid_layout(size, window_, levels_);
      } catch (const std::invalid_argument& e) {
        throw kestrel::Error(kestrel::ErrorCode::kNode, e.what());
      }
      layout.size = size;
    }
    int last_level = levels_;
    auto previous = ctx.input<kestrel::Detections>("detections");
    if (early_exit_ > 0 && previous && !previous->items.empty() &&
        previous->items.front().score >= early_exit_) {
      last_level = level_near(layout, previous->items.front().box);
    }
    auto out = ctx.reuse<kestrel::Rois>("rois");  // its vector keeps its capacity
    out->frame_size = size;
    out->boxes.clear();
    for (const auto& w : layout.windows) {
      if (w.level <= last_level) out->boxes.push_back(w.box);
    }
    ctx.emit("rois", std::move(out));
  }

 private:
  int level_near(const Layout& layout, const cv::Rect2f& target) const {
    cv::Point2f c(target.x + target.width / 2, target.y + target.height / 2);
    float best = 1e30f;
    int level = levels_;
    for (const auto& w : layout.windows) {
      float dx = w.box.x + w.box.width / 2.0f - c.x, dy = w.box.y + w.box.height / 2.0f - c.y;
      if (dx * dx + dy * dy < best) best = dx * dx + dy * dy, level = w.level;
    }
    return level;
  }

  int window_ = 70, levels_ = 2;
  double early_exit_ = 0;
};

}  // namespace

KESTREL_NODE(GridCheck, "grid_check");
