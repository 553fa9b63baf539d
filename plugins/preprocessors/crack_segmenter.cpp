#include <kestrel/plugin.hpp>
#include <kestrel/vision/crack_segment.hpp>
#include <kestrel/vision/gray.hpp>
#include <kestrel/vision/types.hpp>
#include <opencv2/imgproc.hpp>

namespace {

namespace kv = kestrel::vision;

// The debug output's panels, in the order of Table 2.5 (Fig 2.21's panels), the input first.
const char* const kPanels[] = {"input",   "erode",     "otsu",    "open",
                               "markers", "watershed", "binding", "result"};

// Thesis §2.3, Table 2.5: crack detection by morphology, Otsu, watershed and a discriminator
// (eqs (2.3)-(2.4) of the text, or Fig 2.22's perpendicular profiles). The steps are in
// kestrel/vision/crack_segment.hpp.
class CrackSegmenter final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Crack segmentation, Table 2.5's seven steps: 1 erode (dark lines widen), 2 Otsu\n"
        "on how much darker each pixel is than the surface around it (the eroded image\n"
        "closed by a background_size square; background_size 0: Otsu on the eroded image, as\n"
        "the thesis), 3 erode and dilate (open_size), 4 the contours of at least min_area as\n"
        "markers, the background marker beyond `band` px of them, 5 cv::watershed, 6 areas\n"
        "whose floods meet bound into one candidate, the line where a candidate meets the\n"
        "background its contact contour, 7 discrimination. discriminator mean (eqs\n"
        "(2.3)-(2.4)): score = mean gray of the contact contour - mean gray of the area,\n"
        "a crack when >= mean_threshold. profile (Fig 2.22): profiles perpendicular to the\n"
        "candidate's axis every profile_step px; score = how far (RMS px) the profiles' dips\n"
        "wander from a straight line (a joint or a scratch stays straight, a crack wanders),\n"
        "a crack when >= profile_threshold; each candidate's piece in each profile_cell px\n"
        "square of the frame is judged alone, so a joint that a crack crosses is rejected\n"
        "away from the crossing; only candidates that pass the mean test are profiled.\n"
        "mask: the step 2 pixels of the accepted candidates (pieces). candidates (when\n"
        "wired): every candidate's outer contour with its score and verdict. debug (when\n"
        "wired, bgr8): `debug` tiles gives the panels input, erode, otsu, open / markers,\n"
        "watershed, binding, result in 4 columns and 2 rows, each at debug_scale of the\n"
        "frame; a panel's name gives that panel alone at the frame's size.\n"
        "Metrics: otsu_level, candidates, accepted (the last frame's).\n"
        "  {\"id\": \"seg\", \"type\": \"crack_segmenter\",\n"
        "   \"inputs\": {\"image\": \"camera.image\"},\n"
        "   \"params\": {\"discriminator\": \"profile\"}}");
    s.input<kestrel::Image>("image").encodings({"bgr8", "rgb8", "mono8"});
    s.output<kestrel::Image>("mask").follows("image").encodings({"mono8"}).doc(
        "255 = crack, the frame's size");
    s.output<kv::Contours>("candidates").doc("vision.contours: score, accepted per candidate");
    // Its size is the frame's for one panel, tiles of debug_scale otherwise: not declared.
    s.output<kestrel::Image>("debug").encodings({"bgr8"}).doc("the steps' images, see `debug`");
    s.param<int>("erode_size", 3, "step 1: erosion kernel width, odd").range(1, 31);
    s.param<int>("background_size", 15, "step 2: surface closing width, odd; 0: none").range(0, 99);
    s.param<double>("otsu_scale", 1.0, "step 2: Otsu's level times this").range(0.1, 10);
    s.param<int>("open_size", 3, "step 3: opening kernel width, odd").range(1, 31);
    s.param<double>("min_area", 30.0, "step 4: smallest marker contour area, px").range(0, 1e7);
    s.param<int>("band", 4, "step 5: undecided band around the markers, px").range(1, 64);
    s.param("discriminator", "profile", "step 7: the test").choices({"mean", "profile"});
    s.param<double>("mean_threshold", 12.0, "step 7: contrast of a crack, gray levels")
        .range(0, 255);
    s.param<double>("profile_threshold", 1.0, "step 7, profile: dip wander of a crack, px")
        .range(0, 100);
    s.param<int>("profile_step", 4, "step 7, profile: profile spacing, px").range(1, 64);
    s.param<int>("profile_cell", 96, "step 7, profile: square judged alone, px; 0: none")
        .range(0, 100000);
    s.param("debug", "tiles", "what the debug output shows")
        .choices({"tiles", "input", "erode", "otsu", "open", "markers", "watershed", "binding",
                  "result"});
    s.param<double>("debug_scale", 0.5, "debug tiles: panel size relative to the frame")
        .range(0.05, 1);
    s.reentrant();
  }
  void configure(const kestrel::Params& p) override {
    auto odd = [&](const char* name, bool zero_ok) {
      const int v = p.get<int>(name);
      if (v % 2 == 0 && !(zero_ok && v == 0)) {
        throw kestrel::Error(kestrel::ErrorCode::kParam, std::string(name) + " (" +
                                                             std::to_string(v) + ") must be odd" +
                                                             (zero_ok ? " or 0" : ""));
      }
      return v;
    };
    s_.erode_size = odd("erode_size", false);
    s_.background_size = odd("background_size", true);
    s_.open_size = odd("open_size", false);
    s_.otsu_scale = p.get<double>("otsu_scale");
    s_.min_area = p.get<double>("min_area");
    s_.band = p.get<int>("band");
    s_.discriminator = p.get<std::string>("discriminator") == "mean"
                           ? kv::CrackDiscriminator::kMean
                           : kv::CrackDiscriminator::kProfile;
    s_.mean_threshold = p.get<double>("mean_threshold");
    s_.profile_threshold = p.get<double>("profile_threshold");
    s_.profile_step = p.get<int>("profile_step");
    s_.profile_cell = p.get<int>("profile_cell");
    const auto d = p.get<std::string>("debug");
    panel_ = -1;
    for (int i = 0; i < 8; ++i) {
      if (d == kPanels[i]) panel_ = i;
    }
    debug_scale_ = p.get<double>("debug_scale");
  }
  void process(kestrel::Context& ctx) override {
    auto in = ctx.input<kestrel::Image>("image");
    const cv::Mat& gray = kv::gray_of(*in, ctx.scratch<cv::Mat>(), "crack_segmenter");
    static const cv::Mat kNone;
    // The colour panels of `debug` are bgr8: an rgb8 frame is swapped into a scratch first.
    const cv::Mat* colour = &kNone;
    if (in->encoding == "bgr8") {
      colour = &in->mat;
    } else if (in->encoding == "rgb8" && ctx.connected("debug")) {
      cv::Mat& bgr = ctx.scratch<cv::Mat>(1);
      cv::cvtColor(in->mat, bgr, cv::COLOR_RGB2BGR);
      colour = &bgr;
    }
    auto& work = ctx.scratch<kv::CrackWork>();
    const bool debug = ctx.connected("debug");
    kv::CrackSteps* steps = debug ? &ctx.scratch<kv::CrackSteps>() : nullptr;
    std::shared_ptr<kv::Contours> candidates;
    if (ctx.connected("candidates")) candidates = ctx.reuse<kv::Contours>("candidates");
    auto mask = ctx.reuse<kestrel::Image>("mask");  // a frame of the same size keeps its block
    kv::segment_cracks(gray, *colour, s_, work, mask->mat, candidates.get(), steps);
    mask->encoding = "mono8";
    ctx.metric("otsu_level", work.otsu_level);
    ctx.metric("candidates", work.candidates);
    ctx.metric("accepted", work.accepted);
    if (debug) emit_debug(ctx, gray, *colour, *steps);
    if (candidates) ctx.emit("candidates", std::move(candidates));
    ctx.emit("mask", std::move(mask));
  }

 private:
  void emit_debug(kestrel::Context& ctx, const cv::Mat& gray, const cv::Mat& colour,
                  const kv::CrackSteps& st) const {
    const cv::Mat* images[] = {colour.empty() ? &gray : &colour,
                               &st.eroded,
                               &st.binary,
                               &st.opened,
                               &st.markers,
                               &st.watershed,
                               &st.binding,
                               &st.result};
    auto out = ctx.reuse<kestrel::Image>("debug");
    out->encoding = "bgr8";
    cv::Mat& bgr = ctx.scratch<cv::Mat>(1);
    auto as_bgr = [&](const cv::Mat& m) -> const cv::Mat& {
      if (m.channels() == 3) return m;
      cv::cvtColor(m, bgr, cv::COLOR_GRAY2BGR);
      return bgr;
    };
    if (panel_ >= 0) {
      as_bgr(*images[panel_]).copyTo(out->mat);
    } else {
      const cv::Size cell(std::max(1, cvRound(gray.cols * debug_scale_)),
                          std::max(1, cvRound(gray.rows * debug_scale_)));
      out->mat.create(cell.height * 2, cell.width * 4, CV_8UC3);
      for (int i = 0; i < 8; ++i) {
        cv::Mat roi = out->mat(
            cv::Rect((i % 4) * cell.width, (i / 4) * cell.height, cell.width, cell.height));
        cv::resize(as_bgr(*images[i]), roi, cell, 0, 0, cv::INTER_AREA);
      }
    }
    ctx.emit("debug", std::move(out));
  }

  kv::CrackSegmentSettings s_;
  int panel_ = -1;  // -1: tiles
  double debug_scale_ = 0.5;
};

}  // namespace

KESTREL_NODE(CrackSegmenter, "crack_segmenter");
