#include <algorithm>
#include <cmath>
#include <cstdint>
#include <fstream>
#include <kestrel/plugin.hpp>
#include <kestrel/vision/conv2d.hpp>
#include <kestrel/vision/types.hpp>
#include <map>
#include <mutex>
#include <opencv2/dnn.hpp>
#include <opencv2/dnn/all_layers.hpp>
#include <opencv2/imgproc.hpp>
#include <sstream>

namespace {

namespace fs = std::filesystem;

// cv::dnn does not expose an ONNX model's metadata_props, so they are read here from the
// protobuf wire format: ModelProto field 14 is a repeated StringStringEntryProto {key = 1,
// value = 2}, and the graph's first input's shape tells a fixed input size; every other field
// is skipped by its wire type. A file that does not parse as a ModelProto with an ir_version
// (field 1) and a graph (field 7) is not an ONNX model.
class WireReader {
 public:
  WireReader(const std::string& bytes, std::size_t begin, std::size_t end)
      : s_(bytes), pos_(begin), end_(end) {}
  bool done() const { return pos_ >= end_; }
  // False when the bytes end inside a value or the wire type is not one protobuf writes.
  bool next(std::uint32_t& field, std::uint32_t& wire, std::uint64_t& value, std::size_t& at) {
    std::uint64_t tag = 0;
    if (!varint(tag)) return false;
    field = std::uint32_t(tag >> 3);
    wire = std::uint32_t(tag & 7);
    at = pos_;
    if (field == 0) return false;
    switch (wire) {
      case 0:
        return varint(value);
      case 1:
        return skip(8);
      case 5:
        return skip(4);
      case 2:
        if (!varint(value) || value > end_ - pos_) return false;
        at = pos_;
        pos_ += std::size_t(value);
        return true;
      default:  // groups (3, 4) are not in onnx.proto; 6, 7 do not exist
        return false;
    }
  }

 private:
  bool varint(std::uint64_t& v) {
    v = 0;
    for (int shift = 0; shift < 64; shift += 7) {
      if (pos_ >= end_) return false;
      const auto b = std::uint8_t(s_[pos_++]);
      v |= std::uint64_t(b & 0x7f) << shift;
      if (!(b & 0x80)) return true;
    }
    return false;
  }
  bool skip(std::size_t n) {
    if (n > end_ - pos_) return false;
    pos_ += n;
    return true;
  }
  const std::string& s_;
  std::size_t pos_, end_;
};

// Walks the fields of the message in bytes [begin, end): calls f(field, wire, value, at) for
// each (for wire type 2, `at` and `value` are the payload's offset and length). False when the
// bytes are not a protobuf message.
template <class F>
bool for_each_field(const std::string& bytes, std::size_t begin, std::size_t end, F&& f) {
  WireReader r(bytes, begin, end);
  std::uint32_t field = 0, wire = 0;
  std::uint64_t value = 0;
  std::size_t at = 0;
  while (!r.done()) {
    if (!r.next(field, wire, value, at)) return false;
    if (!f(field, wire, value, at)) return false;
  }
  return true;
}

// What the node reads of an ONNX file besides what cv::dnn reads.
struct OnnxInfo {
  std::map<std::string, std::string> meta;
  /// The graph's first input's dims (N, C, H, W for an image model): a dim_value, or -1 for
  /// a dim_param or a dim with neither; empty when the input has no tensor shape.
  std::vector<std::int64_t> input_dims;
};

// ModelProto.graph (7) -> GraphProto.input (11, the first) -> ValueInfoProto.type (2) ->
// TypeProto.tensor_type (1) -> TypeProto.Tensor.shape (2) -> TensorShapeProto.dim (1) ->
// Dimension.dim_value (1) | dim_param (2).
bool first_input_dims(const std::string& bytes, std::size_t begin, std::size_t end,
                      std::vector<std::int64_t>& dims) {
  // The payload of the first field `wanted` of wire type 2 in [b, e), or false.
  auto sub = [&](std::size_t b, std::size_t e, std::uint32_t wanted, std::size_t& sb,
                 std::size_t& se) {
    bool found = false;
    const bool ok = for_each_field(bytes, b, e, [&](auto f, auto w, auto v, auto at) {
      if (!found && f == wanted && w == 2) {
        found = true;
        sb = at;
        se = at + std::size_t(v);
      }
      return true;
    });
    return ok && found;
  };
  std::size_t b = begin, e = end;
  for (std::uint32_t field : {11u, 2u, 1u, 2u}) {  // input, type, tensor_type, shape
    std::size_t nb = 0, ne = 0;
    if (!sub(b, e, field, nb, ne)) return false;
    b = nb;
    e = ne;
  }
  return for_each_field(bytes, b, e, [&](auto f, auto w, auto v, auto at) {
    if (f != 1 || w != 2) return true;
    std::int64_t d = -1;
    const bool ok =
        for_each_field(bytes, at, at + std::size_t(v), [&](auto f2, auto w2, auto v2, auto) {
          if (f2 == 1 && w2 == 0) d = std::int64_t(v2);
          return true;
        });
    dims.push_back(d);
    return ok;
  });
}

// The model's metadata_props and input shape; throws Error naming `where` and the file when it
// is not ONNX.
OnnxInfo onnx_info(const fs::path& path, const std::string& where) {
  std::ifstream in(path, std::ios::binary);
  if (!in)
    throw kestrel::Error(kestrel::ErrorCode::kIo, where + "cannot read '" + path.string() + "'");
  std::ostringstream buf;
  buf << in.rdbuf();
  const std::string bytes = buf.str();
  OnnxInfo info;
  bool has_ir = false, has_graph = false, entries_ok = true;
  const bool ok =
      for_each_field(bytes, 0, bytes.size(), [&](auto field, auto wire, auto value, auto at) {
        has_ir |= field == 1 && wire == 0;
        if (field == 7 && wire == 2) {
          has_graph = true;
          // A shape that does not parse is no shape: cv::dnn's trial run still checks the size.
          std::vector<std::int64_t> dims;
          if (first_input_dims(bytes, at, at + std::size_t(value), dims)) info.input_dims = dims;
        }
        if (field == 14 && wire == 2) {
          std::string key, val;
          entries_ok &= for_each_field(bytes, at, at + std::size_t(value),
                                       [&](auto f, auto w, auto n, auto a) {
                                         if (w == 2 && f == 1)
                                           key = bytes.substr(a, std::size_t(n));
                                         if (w == 2 && f == 2)
                                           val = bytes.substr(a, std::size_t(n));
                                         return true;
                                       });
          info.meta[key] = val;
        }
        return true;
      });
  if (!ok || !entries_ok || !has_ir || !has_graph) {
    throw kestrel::Error(
        kestrel::ErrorCode::kParam,
        where + "'" + path.string() + "' is not an ONNX model (" +
            (ok && entries_ok ? "no ir_version or graph" : "not a protobuf message") + ")");
  }
  return info;
}

std::vector<double> number_list(const std::string& text) {
  std::vector<double> v;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) v.push_back(std::stod(item));
  return v;
}

std::vector<std::string> name_list(const std::string& text) {
  std::vector<std::string> v;
  std::stringstream ss(text);
  std::string item;
  while (std::getline(ss, item, ',')) v.push_back(item);
  return v;
}

// A convolution layer for cv::dnn computed by kestrel::vision::DirectConv2d, for layers with
// few taps (conv2d.hpp says why: cv::dnn's im2col does not shrink with the kernel count, so 3
// selected kernels would cost nearly what 10 do). create() stands in for cv::dnn's
// "Convolution" while the cnn node imports a model (registered for the import only; the ONNX
// importer makes every layer then). A layer that does not qualify (grouped, strided, more
// than kMaxTaps taps a kernel, weights that are not constants) is cv::dnn's own, as made
// without it. A direct layer takes a following plain ReLU into its loop, as cv::dnn's own
// would, and no batch-norm or other fusion (that layer then runs by itself). Its type is
// "DirectConvolution": cv::dnn takes a layer of type "Convolution" for its own class. CPU
// only: the node sets that target.
class DirectConvolutionLayer final : public cv::dnn::Layer {
 public:
  // Taps a kernel (in channels x kernel height x width) up to which the direct loop runs:
  // a 7x7 kernel on one channel (49), a 3x3 on three (27).
  static constexpr int kMaxTaps = 64;
  static constexpr const char* kType = "DirectConvolution";

  DirectConvolutionLayer(const cv::dnn::LayerParams& params,
                         cv::Ptr<cv::dnn::BaseConvolutionLayer> shapes)
      : Layer(params), shapes_(std::move(shapes)) {
    type = kType;
  }

  static cv::Ptr<cv::dnn::Layer> create(cv::dnn::LayerParams& params) {
    cv::Ptr<cv::dnn::BaseConvolutionLayer> own = cv::dnn::ConvolutionLayer::create(params);
    const cv::Mat w = params.blobs.empty() ? cv::Mat() : params.blobs[0];
    auto ones = [](const std::vector<std::size_t>& v) {
      return std::all_of(v.begin(), v.end(), [](std::size_t x) { return x == 1; });
    };
    // An ONNX auto_pad (padMode) is left to cv::dnn: its SAME padding is (k - 1) / 2 a side
    // whatever the dilation, and its output size is the input's.
    const bool direct = params.get<int>("group", 1) == 1 && w.dims == 4 && w.type() == CV_32F &&
                        own->kernel_size.size() == 2 && ones(own->strides) &&
                        own->padMode.empty() &&
                        std::int64_t(w.size[1]) * w.size[2] * w.size[3] <= kMaxTaps;
    if (!direct) return own;
    return cv::makePtr<DirectConvolutionLayer>(params, own);
  }

  // Output shapes and the padding come from cv::dnn's own layer (shapes_), which reads the
  // same params; it computes nothing here.
  bool getMemoryShapes(const std::vector<cv::dnn::MatShape>& inputs, const int required,
                       std::vector<cv::dnn::MatShape>& outputs,
                       std::vector<cv::dnn::MatShape>& internals) const override {
    shapes_->getMemoryShapes(inputs, required, outputs, internals);
    internals.clear();
    return false;
  }

  bool supportBackend(int backend) override { return backend == cv::dnn::DNN_BACKEND_OPENCV; }

  // The same arithmetic as cv::dnn's own layer: Net::getFLOPS counts it alike.
  std::int64_t getFLOPS(const std::vector<cv::dnn::MatShape>& inputs,
                        const std::vector<cv::dnn::MatShape>& outputs) const override {
    return shapes_->getFLOPS(inputs, outputs);
  }

  void finalize(cv::InputArrayOfArrays inputs, cv::OutputArrayOfArrays outputs) override {
    // cv::dnn's own layer reads the kernel, dilation and padding from the params; the weights
    // and the bias are the blobs.
    shapes_->finalize(inputs, outputs);
    const cv::Mat& w = blobs.at(0);
    kestrel::vision::Conv2dShape s;
    s.out_channels = w.size[0];
    s.in_channels = w.size[1];
    s.kernel_h = w.size[2];
    s.kernel_w = w.size[3];
    s.dilation_h = int(shapes_->dilations.at(0));
    s.dilation_w = int(shapes_->dilations.at(1));
    s.pad_top = int(shapes_->pads_begin.at(0));
    s.pad_left = int(shapes_->pads_begin.at(1));
    s.pad_bottom = int(shapes_->pads_end.at(0));
    s.pad_right = int(shapes_->pads_end.at(1));
    std::vector<float> bias;
    if (blobs.size() > 1) {
      cv::Mat b;
      blobs[1].convertTo(b, CV_32F);
      bias.assign(b.ptr<float>(), b.ptr<float>() + b.total());
    }
    const float* wp = w.ptr<float>();
    conv_ = kestrel::vision::DirectConv2d(s, std::vector<float>(wp, wp + w.total()),
                                          std::move(bias));
  }

  // cv::dnn offers each activation that follows in turn: one plain ReLU is taken, anything
  // after it runs as its own layer (as cv::dnn's own layer refuses a second activation). An
  // empty layer undoes the fusion.
  bool setActivation(const cv::Ptr<cv::dnn::ActivationLayer>& layer) override {
    if (layer.empty()) {
      relu_ = false;
      return false;
    }
    if (relu_) return false;
    auto relu = layer.dynamicCast<cv::dnn::ReLULayer>();
    relu_ = !relu.empty() && relu->negativeSlope == 0.0f;
    return relu_;
  }

  void forward(cv::InputArrayOfArrays inputs_arr, cv::OutputArrayOfArrays outputs_arr,
               cv::OutputArrayOfArrays) override {
    // Views of the first input and output: no vectors of Mats made a call.
    const cv::Mat in = inputs_arr.getMat(0);
    cv::Mat& out = outputs_arr.getMatRef(0);
    const auto& s = conv_.shape();
    CV_Assert(in.dims == 4 && in.type() == CV_32F && in.isContinuous() &&
              in.size[1] == s.in_channels);
    CV_Assert(out.dims == 4 && out.type() == CV_32F && out.isContinuous() &&
              out.size[0] == in.size[0] && out.size[1] == s.out_channels &&
              out.size[2] == conv_.out_height(in.size[2]) &&
              out.size[3] == conv_.out_width(in.size[3]));
    conv_.run(in.ptr<float>(), in.size[0], in.size[2], in.size[3], out.ptr<float>(), relu_);
  }

 private:
  cv::Ptr<cv::dnn::BaseConvolutionLayer> shapes_;
  bool relu_ = false;
  kestrel::vision::DirectConv2d conv_;
};

// Thesis section 2.3: the CNN of Table 2.2/2.4 (trained by tools/train_cnn.py) run by
// cv::dnn; with a GAP head the class activation map of section 2.3.2 (Fig 2.19).
class Cnn final : public kestrel::Node {
 public:
  static void describe(kestrel::Spec& s) {
    s.doc(
        "Runs an ONNX classifier (tools/train_cnn.py writes them) through OpenCV's cv::dnn.\n"
        "Exactly one of the inputs `image` and `patches` is wired.\n"
        "mode patch: the image is resized to the model's input size; `classes` has one\n"
        "verdict, scores = the softmax per class. With `patches` (mode patch; thesis section\n"
        "2.4: region proposals, e.g. crop_resize's 28x28 candidates) every patch is converted\n"
        "to the model's channels and size and all of a packet's patches go through the net in\n"
        "one batched forward pass: `classes` has one verdict per patch, in order, roi = the\n"
        "patch's roi; `detections` the patches whose verdict is target_class, box = roi, score\n"
        "= that class's probability, best first (in patch mode `detections` is only made when\n"
        "wired; from an image its box is the whole image). A packet without patches gives\n"
        "empty outputs, and the net does not run. mode frame: the whole frame goes through a\n"
        "model with a GAP head (convolutions, global average pooling, one linear layer);\n"
        "thesis Fig 2.19's class activation maps CAM_c = sum_k w_{c,k} A_k + b_c over the last\n"
        "convolution maps A_k become, by a softmax over classes at each location, the\n"
        "probability of each class there. `detections.heat_map` is that probability for\n"
        "`target_class` (CV_32F, in [0, 1], frame size, bilinear upsampling); its boxes are\n"
        "the connected regions where it is >= cam_threshold; `mask` (mono8 0/255, frame size)\n"
        "is those regions, or with refine dark (CAM-gated dark pixels) only their pixels\n"
        "darker by more than dark_offset than the mean of a background_size square around\n"
        "them, in 8-connected groups of at least min_blob pixels: the maps have a quarter of\n"
        "the frame's resolution, a crack is a few pixels wide, darker than the concrete\n"
        "around it and long (aggregate speckle is dark too, but in small dots).\n"
        "Input size, mean, scale, swap_rb and class names come from the params, else from\n"
        "the model's metadata_props (kestrel.input_size \"W,H\", kestrel.mean, kestrel.scale,\n"
        "kestrel.swap_rb, kestrel.classes \"a,b\"); pixels go in as (value - mean) * scale.\n"
        "Metrics: forward_ms and layer_ms.<layer>, means per forward call from getPerfProfile\n"
        "(0 for a layer cv::dnn fused into the one before); items, the mean patches per call,\n"
        "and forward_ms_per_item and layer_ms_per_item.<layer>, per patch (Table 2.8's times\n"
        "per proposal: train_cnn.py --arch circle names the layers conv, fc, out). A model\n"
        "with a fixed input height and width other than input_size fails at configure.\n"
        "frame_scale < 1 feeds the net a smaller frame (cheaper; the mask stays full size).\n"
        "convolution auto: a convolution of stride 1, ungrouped, with at most 64 taps a\n"
        "kernel (in channels x kernel area) is computed directly from its taps, its cost in\n"
        "proportion to its kernels (thesis Table 2.8's selective kernels), where cv::dnn's\n"
        "own lays out every window first (metric direct_conv_layers); dnn: cv::dnn's own.\n"
        "One call at a time: a cv::dnn::Net may not run two forward passes at once.\n"
        "  {\"id\": \"cnn\", \"type\": \"cnn\", \"inputs\": {\"image\": \"camera.image\"},\n"
        "   \"params\": {\"model\": \"models/crack_cnn.onnx\", \"mode\": \"frame\"}}\n"
        "  {\"id\": \"cnn\", \"type\": \"cnn\", \"inputs\": {\"patches\": \"crop.patches\"},\n"
        "   \"params\": {\"model\": \"models/circle_cnn_k3.onnx\", \"target_class\": \"target\"}}");
    s.input<kestrel::Image>("image")
        .optional()
        .encodings({"mono8", "bgr8", "rgb8"})
        .doc("converted to the model's channels (wire this or patches)");
    s.input<kestrel::vision::Patches>("patches").optional().doc(
        "mode patch: one frame's patches (mono8, bgr8 or rgb8), one batched forward pass");
    s.output<kestrel::vision::Classes>("classes").doc(
        "one verdict per patch, or for the image (frame: the GAP output), scores per class");
    s.output<kestrel::Detections>("detections")
        .doc(
            "frame mode: target-class regions of the CAM, best first, and heat_map; patch "
            "mode: the target-class patches, best first");
    s.output<kestrel::Image>("mask").follows("image").encodings({"mono8"}).doc(
        "frame mode: 0/255 target-class pixels, the frame's size");
    s.param<fs::path>("model", fs::path(), "ONNX model file").existing_file().required();
    s.param("mode", "patch", "patch: classify the image; frame: CAM over the whole frame")
        .choices({"patch", "frame"});
    s.param("input_size", std::vector<double>{},
            "[width, height] of the model's input; [] = kestrel.input_size (patch mode)")
        .range(1, 1 << 16);
    s.param("mean", std::vector<double>{}, "subtracted per channel; [] = kestrel.mean, else 0")
        .range(-1e6, 1e6);
    s.param<double>("scale", 0.0, "multiplies (value - mean); 0 = kestrel.scale, else 1/255")
        .range(0, 1e6);
    s.param("swap_rb", "model", "swap red and blue of a 3-channel model's input")
        .choices({"model", "true", "false"});
    s.param("class_names", nlohmann::json::array(),
            "names of the model's outputs in order; [] = kestrel.classes, else class<i>");
    s.param("target_class", "crack", "class of the heat map, mask and detections");
    s.param<double>("cam_threshold", 0.7, "least probability of target_class in a region")
        .range(0, 1);
    s.param("refine", "dark", "mask inside the regions: all pixels, or the dark ones")
        .choices({"none", "dark"});
    s.param<double>("dark_offset", 12.0, "refine dark: gray levels below the local mean")
        .range(0, 255);
    s.param<int>("background_size", 15, "refine dark: side of the local-mean window (odd)")
        .range(3, 255);
    s.param<double>("frame_scale", 1.0, "frame mode: the frame is resized by this for the net")
        .range(0.1, 4);
    s.param<int>("min_blob", 30, "refine dark: least pixels of a connected dark group")
        .range(0, 1 << 20);
    s.param<int>("min_area", 0, "least region area in pixels for a detection").range(0, 1 << 30);
    s.param("convolution", "auto",
            "auto: layers of stride 1 with up to 64 taps a kernel run direct (cost ~ kernels); "
            "dnn: cv::dnn's own for all")
        .choices({"auto", "dnn"});
  }

  void configure(const kestrel::Params& p) override {
    path_ = p.get<fs::path>("model");
    where_ = "cnn '" + p.node_id() + "': ";
    if (path_.empty())
      throw kestrel::Error(kestrel::ErrorCode::kParam, where_ + "model is required");
    frame_mode_ = p.get<std::string>("mode") == "frame";
    // The metadata parse is cheap and catches a file that is not ONNX at validate time.
    const OnnxInfo info = onnx_info(path_, where_);
    const auto& meta = info.meta;
    auto meta_numbers = [&](const char* key) {
      auto it = meta.find(key);
      try {
        return it == meta.end() ? std::vector<double>{} : number_list(it->second);
      } catch (const std::exception&) {
        throw kestrel::Error(kestrel::ErrorCode::kParam, where_ + "model '" + path_.string() +
                                                             "': metadata " + key + " '" +
                                                             it->second + "' is not a number list");
      }
    };
    auto size = p.get<std::vector<double>>("input_size");
    if (size.empty()) size = meta_numbers("kestrel.input_size");
    if (!size.empty()) {
      // The metadata's values have not been through the param's range: check them alike.
      auto whole = [](double v) {
        return std::isfinite(v) && v >= 1 && v <= 65536 && v == std::floor(v);
      };
      if (size.size() != 2 || !whole(size[0]) || !whole(size[1])) {
        throw kestrel::Error(kestrel::ErrorCode::kParam,
                             where_ +
                                 "input_size must be [width, height], whole numbers from 1 "
                                 "to 65536");
      }
      input_size_ = cv::Size(int(size[0]), int(size[1]));
      // A model exported with a fixed height and width takes nothing else: say so now, with
      // both sizes, rather than as cv::dnn's shape error at start.
      const auto& d = info.input_dims;
      if (d.size() == 4 && d[2] > 0 && d[3] > 0 &&
          (d[3] != input_size_.width || d[2] != input_size_.height)) {
        throw kestrel::Error(kestrel::ErrorCode::kParam,
                             where_ + "model '" + path_.string() + "' takes " +
                                 std::to_string(d[3]) + "x" + std::to_string(d[2]) +
                                 " inputs, input_size is " + std::to_string(input_size_.width) +
                                 "x" + std::to_string(input_size_.height));
      }
    } else if (!frame_mode_) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           where_ + "model '" + path_.string() +
                               "' has no kestrel.input_size metadata: set input_size");
    }
    auto mean = p.get<std::vector<double>>("mean");
    if (mean.empty()) mean = meta_numbers("kestrel.mean");
    if (mean.size() > 4) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, where_ + "mean has more than 4 channels");
    }
    for (double m : mean) {
      if (!std::isfinite(m))
        throw kestrel::Error(kestrel::ErrorCode::kParam, where_ + "mean must be finite numbers");
    }
    for (std::size_t i = 0; i < 4; ++i)
      mean_[int(i)] = mean.empty() ? 0.0 : mean[std::min(i, mean.size() - 1)];
    scale_ = p.get<double>("scale");
    if (scale_ == 0) {
      auto s = meta_numbers("kestrel.scale");
      scale_ = s.empty() ? 1.0 / 255 : s[0];
      if (s.size() > 1 || !std::isfinite(scale_) || scale_ <= 0) {
        throw kestrel::Error(kestrel::ErrorCode::kParam,
                             where_ + "model '" + path_.string() +
                                 "': metadata kestrel.scale must be one finite number above 0");
      }
    }
    const std::string swap = p.get<std::string>("swap_rb");
    auto it = meta.find("kestrel.swap_rb");
    swap_rb_ = swap == "model" ? it != meta.end() && it->second == "1" : swap == "true";
    const nlohmann::json& names = p.at("class_names");
    if (!names.is_array()) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, where_ + "class_names must be a list");
    }
    for (const auto& n : names) {
      if (!n.is_string()) {
        throw kestrel::Error(kestrel::ErrorCode::kParam,
                             where_ + "class_names must be a list of strings");
      }
      class_names_.push_back(n.get<std::string>());
    }
    if (class_names_.empty() && meta.count("kestrel.classes")) {
      class_names_ = name_list(meta.at("kestrel.classes"));
    }
    target_name_ = p.get<std::string>("target_class");
    cam_threshold_ = float(p.get<double>("cam_threshold"));
    refine_dark_ = p.get<std::string>("refine") == "dark";
    dark_offset_ = p.get<double>("dark_offset");
    background_size_ = p.get<int>("background_size");
    if (background_size_ % 2 == 0) {
      throw kestrel::Error(
          kestrel::ErrorCode::kParam,
          where_ + "background_size must be odd, not " + std::to_string(background_size_));
    }
    min_area_ = p.get<int>("min_area");
    min_blob_ = p.get<int>("min_blob");
    frame_scale_ = p.get<double>("frame_scale");
    direct_conv_ = p.get<std::string>("convolution") == "auto";
  }

  void start() override {
    const std::string file = "model '" + path_.string() + "'";
    try {
      if (direct_conv_) {
        // The direct layers stand in for "Convolution" while this model's layers are made
        // (the factory keeps a stack per type: cv::dnn's own is back after this). cv::dnn's
        // registry is the process's: two cnn nodes starting at once take turns.
        static std::mutex import_mutex;
        const std::lock_guard<std::mutex> lock(import_mutex);
        struct Registration {
          Registration() {
            cv::dnn::LayerFactory::registerLayer("Convolution", DirectConvolutionLayer::create);
          }
          ~Registration() { cv::dnn::LayerFactory::unregisterLayer("Convolution"); }
        } registration;
        net_ = cv::dnn::readNetFromONNX(path_.string());
      } else {
        net_ = cv::dnn::readNetFromONNX(path_.string());
      }
    } catch (const cv::Exception& e) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           where_ + "cv::dnn cannot read " + file + ": " + e.err);
    }
    if (net_.empty())
      throw kestrel::Error(kestrel::ErrorCode::kParam, where_ + file + " has no layers");
    net_.setPreferableBackend(cv::dnn::DNN_BACKEND_OPENCV);
    net_.setPreferableTarget(cv::dnn::DNN_TARGET_CPU);
    layer_names_ = net_.getLayerNames();
    channels_ = 1;
    direct_layers_ = 0;
    for (const auto& name : layer_names_) {
      if (net_.getLayer(net_.getLayerId(name))->type == DirectConvolutionLayer::kType)
        ++direct_layers_;
    }
    for (const auto& name : layer_names_) {
      auto layer = net_.getLayer(net_.getLayerId(name));
      if ((layer->type == "Convolution" || layer->type == DirectConvolutionLayer::kType) &&
          !layer->blobs.empty() && layer->blobs[0].dims == 4) {
        channels_ = layer->blobs[0].size[1];  // weights: out x in x kh x kw
        break;
      }
    }
    if (channels_ != 1 && channels_ != 3) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, where_ + file + " takes " +
                                                           std::to_string(channels_) +
                                                           " channels; the node feeds 1 or 3");
    }
    if (frame_mode_) find_gap_head(file);
    if (!frame_mode_ && context().connected("mask")) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           where_ + "output mask comes from mode frame only");
    }
    patch_detections_ = !frame_mode_ && context().connected("detections");
    // A trial run at the input size: a size the model does not take fails here, not on the
    // first frame.
    const cv::Size trial = input_size_.empty() ? cv::Size(64, 64) : input_size_;
    cv::Mat prob;
    try {
      net_.setInput(cv::Mat(std::vector<int>{1, channels_, trial.height, trial.width}, CV_32F,
                            cv::Scalar(0)));
      prob = net_.forward();
    } catch (const cv::Exception& e) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           where_ + file + " does not take a " + std::to_string(trial.width) + "x" +
                               std::to_string(trial.height) + " input: " + e.err);
    }
    outputs_ = int(prob.total());
    if (class_names_.empty()) {
      for (int i = 0; i < outputs_; ++i) class_names_.push_back("class" + std::to_string(i));
    }
    if (int(class_names_.size()) != outputs_) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           where_ + file + " has " + std::to_string(outputs_) + " outputs, " +
                               std::to_string(class_names_.size()) + " class names were given");
    }
    target_ = -1;
    for (int i = 0; i < outputs_; ++i) {
      if (class_names_[std::size_t(i)] == target_name_) target_ = i;
    }
    if ((frame_mode_ || patch_detections_) && target_ < 0) {
      throw kestrel::Error(kestrel::ErrorCode::kParam, where_ + "target_class '" + target_name_ +
                                                           "' is not a class of " + file);
    }
    layer_ticks_.assign(layer_names_.size(), 0.0);
    total_ticks_ = 0;
    calls_ = 0;
    items_ = 0;
  }

  void process(kestrel::Context& ctx) override {
    auto patches = ctx.input<kestrel::vision::Patches>("patches");
    auto in = ctx.input<kestrel::Image>("image");
    // A node cannot see its wiring before its first call; a cnn with neither input wired
    // runs as a source, and its first call lands here with nothing.
    if (patches && in) {
      throw kestrel::Error(kestrel::ErrorCode::kGraph,
                           where_ + "inputs image and patches are both wired: wire one of them");
    }
    if (!patches && !in) {
      throw kestrel::Error(kestrel::ErrorCode::kGraph,
                           where_ + "neither input image nor patches is wired: wire one of them");
    }
    if (patches) {
      classify_patches(ctx, *patches);
      return;
    }
    if (in->mat.empty()) throw kestrel::Error(kestrel::ErrorCode::kNode, where_ + "empty image");
    // Views of the input must not outlive the call, a throw included: a pooled frame still
    // shared when its producer reuses it loses its block (Recycle), and a steady stream would
    // allocate.
    struct DropViews {
      Cnn& self;
      const cv::Mat& input;
      ~DropViews() {
        self.gray_or_color_.release();
        if (self.gray_.data == input.data) self.gray_.release();
      }
    } drop{*this, in->mat};
    to_channels(*in);
    if (frame_mode_) {
      const cv::Size scaled(int(std::lround(in->mat.cols * frame_scale_)),
                            int(std::lround(in->mat.rows * frame_scale_)));
      if (scaled.width < 1 || scaled.height < 1) {
        throw kestrel::Error(kestrel::ErrorCode::kNode,
                             where_ + "a " + std::to_string(in->mat.cols) + "x" +
                                 std::to_string(in->mat.rows) + " frame at frame_scale " +
                                 std::to_string(frame_scale_) + " has no pixel left");
      }
      // The net's cost grows with the pixels; the map it gives is coarse at any scale, and
      // the mask's pixels come from the full-size frame (refine dark).
      if (frame_scale_ != 1.0) {
        cv::resize(gray_or_color_, scaled_, cv::Size(), frame_scale_, frame_scale_,
                   frame_scale_ < 1 ? cv::INTER_AREA : cv::INTER_LINEAR);
      }
      cv::dnn::blobFromImage(frame_scale_ != 1.0 ? scaled_ : gray_or_color_, blob_, scale_,
                             cv::Size(), mean_, swap_rb_, false, CV_32F);
    } else {
      cv::dnn::blobFromImage(gray_or_color_, blob_, scale_, input_size_, mean_, swap_rb_, false,
                             CV_32F);
    }
    try {
      net_.setInput(blob_);
      if (frame_mode_) {
        net_.forward(outs_, out_names_);
      } else {
        outs_.resize(1);
        outs_[0] = net_.forward();
      }
    } catch (const cv::Exception& e) {
      throw kestrel::Error(kestrel::ErrorCode::kNode, where_ + "cv::dnn failed on a " +
                                                          std::to_string(in->mat.cols) + "x" +
                                                          std::to_string(in->mat.rows) + " " +
                                                          in->encoding + " image: " + e.err);
    }
    account(ctx, 1);
    const cv::Mat& prob = frame_mode_ ? outs_[1] : outs_[0];
    auto classes = ctx.reuse<kestrel::vision::Classes>("classes");
    classes->frame_size = in->mat.size();
    classes->items.resize(1);
    auto& c = classes->items[0];
    c.scores.assign(prob.ptr<float>(), prob.ptr<float>() + outputs_);
    c.label = int(std::max_element(c.scores.begin(), c.scores.end()) - c.scores.begin());
    c.name = class_names_[std::size_t(c.label)];
    c.distance = 0;
    c.mu = 0;
    c.roi = cv::Rect(cv::Point(), in->mat.size());
    c.shape = cv::Rect2f();
    if (patch_detections_) emit_patch_detections(ctx, *classes);
    ctx.emit("classes", std::move(classes));
    if (frame_mode_) emit_cam(ctx, *in);
  }

  void stop() override {
    if (calls_) {
      publish(context());
    } else {
      context().metric("direct_conv_layers", direct_layers_);
    }
  }

 private:
  // Thesis section 2.4: a frame's region proposals, all in one forward pass (N x C x H x W).
  void classify_patches(kestrel::Context& ctx, const kestrel::vision::Patches& p) {
    if (frame_mode_) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           where_ + "mode frame takes an image, not patches");
    }
    const std::size_t n = p.images.size();
    if (p.rois.size() != n) {
      throw kestrel::Error(kestrel::ErrorCode::kNode, where_ + "a packet of " + std::to_string(n) +
                                                          " patches has " +
                                                          std::to_string(p.rois.size()) + " rois");
    }
    // The views into the frame go at the end of the call, a throw included (see process).
    struct DropViews {
      std::vector<cv::Mat>& batch;
      ~DropViews() {
        for (cv::Mat& m : batch) m.release();
      }
    } drop{batch_};
    batch_.resize(n);
    if (patch_bufs_.size() < n) patch_bufs_.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      batch_[i] = patch_channels(p.images[i], p.encoding, "patch " + std::to_string(i),
                                 patch_bufs_[i]);
    }
    auto classes = ctx.reuse<kestrel::vision::Classes>("classes");
    classes->frame_size = p.frame_size;
    classes->items.resize(n);
    if (n) {
      // blobFromImages resizes each patch to the input size where it differs.
      cv::dnn::blobFromImages(batch_, blob_, scale_, input_size_, mean_, swap_rb_, false, CV_32F);
      try {
        net_.setInput(blob_);
        outs_.resize(1);
        outs_[0] = net_.forward();
      } catch (const cv::Exception& e) {
        throw kestrel::Error(kestrel::ErrorCode::kNode, where_ + "cv::dnn failed on " +
                                                            std::to_string(n) + " " + p.encoding +
                                                            " patches: " + e.err);
      }
      account(ctx, n);
      const cv::Mat& prob = outs_[0];  // N x classes
      if (prob.total() != n * std::size_t(outputs_)) {
        throw kestrel::Error(kestrel::ErrorCode::kNode,
                             where_ + "the net gave " + std::to_string(prob.total()) +
                                 " values for " + std::to_string(n) + " patches of " +
                                 std::to_string(outputs_) + " classes");
      }
      const float* v = prob.ptr<float>();
      for (std::size_t i = 0; i < n; ++i) {
        auto& c = classes->items[i];
        c.scores.assign(v + i * std::size_t(outputs_), v + (i + 1) * std::size_t(outputs_));
        c.label = int(std::max_element(c.scores.begin(), c.scores.end()) - c.scores.begin());
        c.name = class_names_[std::size_t(c.label)];
        c.distance = 0;
        c.mu = 0;
        c.roi = p.rois[i];
        c.shape = cv::Rect2f();
      }
    }
    if (patch_detections_) emit_patch_detections(ctx, *classes);
    ctx.emit("classes", std::move(classes));
  }

  // Patch mode's detections: the verdicts of target_class, box = the roi, best first.
  void emit_patch_detections(kestrel::Context& ctx, const kestrel::vision::Classes& classes) {
    auto dets = ctx.reuse<kestrel::Detections>("detections");
    dets->frame_size = classes.frame_size;
    dets->heat_map.release();
    dets->items.clear();
    for (const auto& c : classes.items) {
      if (c.label != target_) continue;
      auto& d = dets->items.emplace_back();
      d.label = target_;
      d.name = target_name_;
      d.score = c.scores[std::size_t(target_)];
      d.box = cv::Rect2f(c.roi);
    }
    std::stable_sort(dets->items.begin(), dets->items.end(),
                     [](const auto& x, const auto& y) { return x.score > y.score; });
    ctx.emit("detections", std::move(dets));
  }

  // Patch i in the model's channels: the patch itself (a view) or `buf`.
  // `m` in the model's channels: `m` itself, or converted into `buf`. `which` names a patch
  // ("patch 3") in the errors; empty for the image input.
  const cv::Mat& patch_channels(const cv::Mat& m, const std::string& encoding,
                                const std::string& which, cv::Mat& buf) {
    const bool mono = encoding == "mono8";
    if (m.empty()) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           where_ + (which.empty() ? "empty image" : which + " is empty"));
    }
    if (m.depth() != CV_8U || (mono ? m.channels() != 1 : m.channels() != 3) ||
        (!mono && encoding != "bgr8" && encoding != "rgb8")) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           where_ + "takes mono8, bgr8 or rgb8 " +
                               (which.empty() ? "images" : "patches") + ", not " + encoding +
                               (which.empty() ? std::string()
                                              : " (" + which + " has " +
                                                    std::to_string(m.channels()) + " channels)"));
    }
    if (channels_ == 1) {
      if (mono) return m;
      cv::cvtColor(m, buf, encoding == "bgr8" ? cv::COLOR_BGR2GRAY : cv::COLOR_RGB2GRAY);
    } else if (mono) {
      cv::cvtColor(m, buf, cv::COLOR_GRAY2BGR);
    } else if (encoding == "rgb8") {  // blobFromImages's swap_rb expects BGR
      cv::cvtColor(m, buf, cv::COLOR_RGB2BGR);
    } else {
      return m;
    }
    return buf;
  }

  // The GAP head: the output layer's input chain, back from the softmax, must be one linear
  // layer on a global average pooling; the pooling's input is the maps A_k of Fig 2.19.
  void find_gap_head(const std::string& file) {
    auto fail = [&](const std::string& why) {
      throw kestrel::Error(kestrel::ErrorCode::kParam,
                           where_ + file + " has no GAP head for mode frame (class activation " +
                               "maps need convolutions, global average pooling and one linear " +
                               "layer): " + why);
    };
    auto single_input = [&](int id) -> cv::Ptr<cv::dnn::Layer> {
      auto ins = net_.getLayerInputs(id);
      return ins.size() == 1 ? ins[0] : cv::Ptr<cv::dnn::Layer>();
    };
    cv::Ptr<cv::dnn::Layer> l = net_.getLayer(net_.getLayerId(layer_names_.back()));
    while (l && (l->type == "Identity" || l->type == "Softmax"))
      l = single_input(net_.getLayerId(l->name));
    if (!l || l->type != "InnerProduct" || l->blobs.empty())
      fail("the output is not a linear layer");
    fc_ = l;
    l = single_input(net_.getLayerId(l->name));
    while (l && (l->type == "Flatten" || l->type == "Reshape" || l->type == "Identity")) {
      l = single_input(net_.getLayerId(l->name));
    }
    auto* pool = l ? dynamic_cast<cv::dnn::PoolingLayer*>(l.get()) : nullptr;
    // PoolingLayer::type: 0 max, 1 average (pooling_layer.cpp's enum).
    if (!pool || !pool->globalPooling || pool->type != 1) {
      fail("the linear layer's input is " +
           (l ? "a " + l->type + " layer" : std::string("not one layer")) +
           ", not a global average pooling");
    }
    auto maps = single_input(net_.getLayerId(l->name));
    if (!maps) fail("the pooling has no single input");
    const cv::Mat& w = fc_->blobs[0];  // classes x K
    if (w.dims != 2) fail("the linear layer's weights are not a matrix");
    fc_weights_ = w.clone();
    fc_bias_ = fc_->blobs.size() > 1 ? fc_->blobs[1].reshape(1, 1).clone()
                                     : cv::Mat::zeros(1, w.rows, CV_32F);
    out_names_ = {maps->name, layer_names_.back()};
  }

  void to_channels(const kestrel::Image& in) {
    const cv::Mat& m = in.mat;
    const bool mono = in.encoding == "mono8";
    // The model's channels: gray into gray_ (refine dark reads it), colour into color_.
    gray_or_color_ = patch_channels(m, in.encoding, std::string(), channels_ == 1 ? gray_ : color_);
    if (frame_mode_ && refine_dark_) {
      if (mono) {
        gray_ = m;
      } else if (channels_ != 1) {
        cv::cvtColor(m, gray_, in.encoding == "bgr8" ? cv::COLOR_BGR2GRAY : cv::COLOR_RGB2GRAY);
      }
    }
  }

  // Fig 2.19: CAM_c = sum_k w_{c,k} A_k (+ b_c), then a softmax over c at each location.
  void emit_cam(kestrel::Context& ctx, const kestrel::Image& in) {
    const cv::Mat& a = outs_[0];  // 1 x K x h x w
    if (a.dims != 4 || a.size[1] != fc_weights_.cols) {
      throw kestrel::Error(kestrel::ErrorCode::kNode,
                           where_ + "the GAP input has " + std::to_string(a.size[1]) +
                               " maps, the linear layer takes " + std::to_string(fc_weights_.cols));
    }
    const int k = a.size[1], h = a.size[2], w = a.size[3];
    const cv::Mat maps(k, h * w, CV_32F, const_cast<float*>(a.ptr<float>()));
    cv::gemm(fc_weights_, maps, 1.0, cv::Mat(), 0.0, cam_);  // C x hw
    const int n = cam_.rows;
    prob_small_.create(h, w, CV_32F);
    float* out = prob_small_.ptr<float>();
    const float* bias = fc_bias_.ptr<float>();
    for (int i = 0; i < h * w; ++i) {
      float top = -INFINITY;
      for (int c = 0; c < n; ++c) top = std::max(top, cam_.at<float>(c, i) + bias[c]);
      float sum = 0, mine = 0;
      for (int c = 0; c < n; ++c) {
        const float e = std::exp(cam_.at<float>(c, i) + bias[c] - top);
        sum += e;
        if (c == target_) mine = e;
      }
      out[i] = mine / sum;
    }
    auto dets = ctx.reuse<kestrel::Detections>("detections");
    dets->frame_size = in.mat.size();
    cv::resize(prob_small_, dets->heat_map, in.mat.size(), 0, 0, cv::INTER_LINEAR);
    auto mask = ctx.reuse<kestrel::Image>("mask");
    mask->encoding = "mono8";
    cv::compare(dets->heat_map, cam_threshold_, region_, cv::CMP_GE);
    const int regions =
        cv::connectedComponentsWithStats(region_, labels_, stats_, centroids_, 8, CV_32S);
    dets->items.clear();
    best_.assign(std::size_t(regions), 0.f);
    for (int y = 0; y < labels_.rows; ++y) {
      const int* l = labels_.ptr<int>(y);
      const float* p = dets->heat_map.ptr<float>(y);
      for (int x = 0; x < labels_.cols; ++x) {
        if (l[x]) best_[std::size_t(l[x])] = std::max(best_[std::size_t(l[x])], p[x]);
      }
    }
    for (int r = 1; r < regions; ++r) {
      if (stats_.at<int>(r, cv::CC_STAT_AREA) < min_area_) continue;
      kestrel::Detection d;
      d.label = target_;
      d.name = target_name_;
      d.score = best_[std::size_t(r)];
      d.box = cv::Rect2f(float(stats_.at<int>(r, cv::CC_STAT_LEFT)),
                         float(stats_.at<int>(r, cv::CC_STAT_TOP)),
                         float(stats_.at<int>(r, cv::CC_STAT_WIDTH)),
                         float(stats_.at<int>(r, cv::CC_STAT_HEIGHT)));
      dets->items.push_back(std::move(d));
    }
    std::stable_sort(dets->items.begin(), dets->items.end(),
                     [](const auto& x, const auto& y) { return x.score > y.score; });
    if (refine_dark_) {
      // CAM-gated dark-pixel selection: a crack pixel is darker than the concrete around it.
      cv::blur(gray_, local_mean_, cv::Size(background_size_, background_size_));
      cv::subtract(local_mean_, gray_, darker_, cv::noArray(), CV_16S);
      cv::compare(darker_, dark_offset_, dark_, cv::CMP_GT);
      cv::bitwise_and(dark_, region_, mask->mat);
      if (min_blob_ > 1) drop_small_blobs(mask->mat);
    } else {
      region_.copyTo(mask->mat);
    }
    ctx.emit("detections", std::move(dets));
    ctx.emit("mask", std::move(mask));
  }

  // Aggregate speckle is dark too, but a crack is a long connected line: dark pixel groups
  // smaller than min_blob pixels are dropped.
  void drop_small_blobs(cv::Mat& mask) {
    const int n = cv::connectedComponentsWithStats(mask, blob_labels_, blob_stats_, blob_centroids_,
                                                   8, CV_32S);
    keep_.assign(std::size_t(n), 0);
    for (int i = 1; i < n; ++i) {
      keep_[std::size_t(i)] = blob_stats_.at<int>(i, cv::CC_STAT_AREA) >= min_blob_ ? 255 : 0;
    }
    for (int y = 0; y < mask.rows; ++y) {
      const int* l = blob_labels_.ptr<int>(y);
      std::uint8_t* m = mask.ptr<std::uint8_t>(y);
      for (int x = 0; x < mask.cols; ++x) m[x] = keep_[std::size_t(l[x])];
    }
  }

  void account(kestrel::Context& ctx, std::size_t items) {
    items_ += std::int64_t(items);
    std::vector<double>& t = timings_;
    total_ticks_ += double(net_.getPerfProfile(t));
    for (std::size_t i = 0; i < t.size() && i < layer_ticks_.size(); ++i) layer_ticks_[i] += t[i];
    // Metrics cost a JSON value each: published now and then, and at stop.
    if (++calls_ % 64 == 1) publish(ctx);
  }

  void publish(kestrel::Context& ctx) {
    const double tick_ms = 1000.0 / cv::getTickFrequency();
    const double ms = tick_ms / double(calls_), item_ms = tick_ms / double(items_);
    ctx.metric("forward_ms", total_ticks_ * ms);
    ctx.metric("forward_ms_per_item", total_ticks_ * item_ms);
    for (std::size_t i = 0; i < layer_names_.size(); ++i) {
      std::string name = layer_names_[i];
      if (name.rfind("onnx_node!", 0) == 0) name = name.substr(10);
      if (!name.empty() && name[0] == '/') name = name.substr(1);
      ctx.metric("layer_ms." + name, layer_ticks_[i] * ms);
      ctx.metric("layer_ms_per_item." + name, layer_ticks_[i] * item_ms);
    }
    ctx.metric("direct_conv_layers", direct_layers_);
    ctx.metric("calls", calls_);
    ctx.metric("items", double(items_) / double(calls_));
  }

  fs::path path_;
  std::string where_;
  bool frame_mode_ = false;
  cv::Size input_size_;
  cv::Scalar mean_;
  double scale_ = 1.0 / 255;
  bool swap_rb_ = false;
  std::vector<std::string> class_names_;
  std::string target_name_;
  float cam_threshold_ = 0.7f;
  bool refine_dark_ = true;
  double dark_offset_ = 12;
  int background_size_ = 15;
  int min_area_ = 0;
  int min_blob_ = 30;
  double frame_scale_ = 1.0;
  bool direct_conv_ = true;

  cv::dnn::Net net_;
  std::vector<cv::String> layer_names_, out_names_;
  int channels_ = 1, outputs_ = 0, target_ = -1, direct_layers_ = 0;
  cv::Ptr<cv::dnn::Layer> fc_;
  cv::Mat fc_weights_, fc_bias_;
  std::vector<double> layer_ticks_, timings_;
  double total_ticks_ = 0;
  std::int64_t calls_ = 0, items_ = 0;
  bool patch_detections_ = false;  // patch mode with detections wired
  // Work buffers (the node is not reentrant: cv::dnn::Net::forward is not safe concurrently).
  cv::Mat gray_, color_, gray_or_color_, scaled_, blob_, cam_, prob_small_, region_, labels_,
      stats_, centroids_, local_mean_, darker_, dark_, blob_labels_, blob_stats_, blob_centroids_;
  std::vector<std::uint8_t> keep_;
  std::vector<cv::Mat> outs_, batch_, patch_bufs_;
  std::vector<float> best_;
};

}  // namespace

KESTREL_NODE(Cnn, "cnn");
