#include "kestrel/vision/glvq_model.hpp"

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>
#include <fstream>
#include <kestrel/error.hpp>
#include <limits>
#include <numeric>
#include <sstream>
#include <stdexcept>
#include <system_error>

#include "kestrel/vision/atomic_file.hpp"
#include "kestrel/vision/random.hpp"

namespace kestrel::vision {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr const char* kFormat = "kestrel.glvq_model";
constexpr int kVersion = 1;
constexpr char kB64[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

static_assert(std::endian::native == std::endian::little, "model files are little-endian");

std::string base64(const void* data, std::size_t n) {
  const auto* p = static_cast<const unsigned char*>(data);
  std::string out;
  out.reserve((n + 2) / 3 * 4);
  for (std::size_t i = 0; i < n; i += 3) {
    unsigned v = unsigned(p[i]) << 16;
    if (i + 1 < n) v |= unsigned(p[i + 1]) << 8;
    if (i + 2 < n) v |= p[i + 2];
    out += kB64[(v >> 18) & 63];
    out += kB64[(v >> 12) & 63];
    out += i + 1 < n ? kB64[(v >> 6) & 63] : '=';
    out += i + 2 < n ? kB64[v & 63] : '=';
  }
  return out;
}

// Returns false on a character outside the alphabet or a bad length.
bool unbase64(const std::string& s, std::vector<unsigned char>& out) {
  if (s.size() % 4) return false;
  int rev[256];
  std::fill(std::begin(rev), std::end(rev), -1);
  for (int i = 0; i < 64; ++i) rev[static_cast<unsigned char>(kB64[i])] = i;
  out.clear();
  for (std::size_t i = 0; i < s.size(); i += 4) {
    unsigned v = 0;
    int pad = 0;
    for (int j = 0; j < 4; ++j) {
      char c = s[i + j];
      if (c == '=' && i + 4 == s.size() && j >= 2) {
        ++pad;
        v <<= 6;
        continue;
      }
      if (pad || rev[static_cast<unsigned char>(c)] < 0) return false;
      v = (v << 6) | unsigned(rev[static_cast<unsigned char>(c)]);
    }
    out.push_back((v >> 16) & 255);
    if (pad < 2) out.push_back((v >> 8) & 255);
    if (pad < 1) out.push_back(v & 255);
  }
  return true;
}

// A float32 array, row-major, as {"shape": [...], "float32le_base64": "..."}.
json pack(const float* data, std::vector<long> shape) {
  long n = 1;
  for (long s : shape) n *= s;
  return {{"shape", shape}, {"float32le_base64", base64(data, std::size_t(n) * sizeof(float))}};
}

[[noreturn]] void bad(const fs::path& file, const std::string& where, const std::string& what) {
  throw Error(ErrorCode::kIo, "model '" + file.string() + "': " + where + ": " + what);
}

std::vector<float> unpack(const fs::path& file, const json& j, const std::string& where,
                          std::vector<long> shape) {
  if (!j.is_object() || !j.contains("shape") || !j.contains("float32le_base64")) {
    bad(file, where, "expected {\"shape\": [...], \"float32le_base64\": \"...\"}");
  }
  if (j["shape"] != json(shape)) {
    bad(file, where, "shape " + j["shape"].dump() + ", expected " + json(shape).dump());
  }
  std::vector<unsigned char> bytes;
  if (!j["float32le_base64"].is_string() ||
      !unbase64(j["float32le_base64"].get<std::string>(), bytes)) {
    bad(file, where + "/float32le_base64", "not base64");
  }
  long n = 1;
  for (long s : shape) n *= s;
  if (bytes.size() != std::size_t(n) * sizeof(float)) {
    bad(file, where, std::to_string(bytes.size()) + " bytes for " + std::to_string(n) + " floats");
  }
  std::vector<float> out(static_cast<std::size_t>(n));
  std::memcpy(out.data(), bytes.data(), bytes.size());
  for (std::size_t i = 0; i < out.size(); ++i) {
    if (!std::isfinite(out[i])) bad(file, where, "value " + std::to_string(i) + " is not finite");
  }
  return out;
}

template <class T>
T field(const fs::path& file, const json& j, const char* key, const std::string& where) {
  if (!j.contains(key)) bad(file, where, std::string("missing \"") + key + "\"");
  try {
    return j[key].get<T>();
  } catch (const json::exception&) {
    bad(file, where + "/" + key, "wrong type: " + j[key].dump().substr(0, 40));
  }
}

}  // namespace

int GlvqModel::class_index(const std::string& name) const {
  auto it = std::find(classes.begin(), classes.end(), name);
  return it == classes.end() ? -1 : int(it - classes.begin());
}

Eigen::MatrixXf GlvqModel::project(const Eigen::MatrixXf& x, int k) const {
  return basis.topRows(k) * (x.colwise() - mean);
}

Verdict GlvqModel::classify(const Eigen::Ref<const Eigen::VectorXf>& z) const {
  // Squared Euclidean distance to every prototype; d2 is the nearest of another class.
  Verdict v;
  float best = std::numeric_limits<float>::infinity();
  int best_i = -1;
  for (int i = 0; i < prototypes.rows(); ++i) {
    float d = (prototypes.row(i).transpose() - z).squaredNorm();
    if (d < best) best = d, best_i = i;
  }
  if (best_i < 0) return v;
  v.label = prototype_labels[std::size_t(best_i)];
  v.d1 = best;
  v.d2 = std::numeric_limits<float>::infinity();
  for (int i = 0; i < prototypes.rows(); ++i) {
    if (prototype_labels[std::size_t(i)] == v.label) continue;
    v.d2 = std::min(v.d2, (prototypes.row(i).transpose() - z).squaredNorm());
  }
  // Eq. (2); one class only, or a sample on both prototypes: the border.
  v.mu = std::isfinite(v.d2) && v.d1 + v.d2 > 0 ? (v.d1 - v.d2) / (v.d1 + v.d2) : 0.0f;
  return v;
}

GlvqModel GlvqModel::load(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) throw Error(ErrorCode::kIo, "model '" + file.string() + "': cannot be read");
  json j;
  try {
    j = json::parse(in);
  } catch (const json::exception& e) {
    bad(file, "/", std::string("not JSON: ") + e.what());
  }
  if (!j.is_object() || j.value("format", "") != kFormat) {
    bad(file, "/format", std::string("expected \"").append(kFormat).append("\""));
  }
  if (j.value("version", 0) != kVersion) {
    bad(file, "/version",
        "version " + j.value("version", json()).dump() + ", this build reads " +
            std::to_string(kVersion));
  }
  GlvqModel m;
  m.classes = field<std::vector<std::string>>(file, j, "classes", "");
  long d = field<long>(file, j, "feature_dim", ""), k = field<long>(file, j, "components", "");
  if (m.classes.size() < 2) bad(file, "/classes", "at least two classes expected");
  if (d < 1 || k < 1 || k > d) bad(file, "/components", "need 1 <= components <= feature_dim");
  const json& pca = j.contains("pca") ? j["pca"] : json();
  if (!pca.is_object()) bad(file, "/pca", "missing");
  auto mean = unpack(file, pca.value("mean", json()), "/pca/mean", {d});
  auto basis = unpack(file, pca.value("basis", json()), "/pca/basis", {k, d});
  auto eig = field<std::vector<float>>(file, pca, "eigenvalues", "/pca");
  if (long(eig.size()) != k) bad(file, "/pca/eigenvalues", "expected " + std::to_string(k));
  const json& pr = j.contains("prototypes") ? j["prototypes"] : json();
  if (!pr.is_object()) bad(file, "/prototypes", "missing");
  m.prototype_labels = field<std::vector<int>>(file, pr, "labels", "/prototypes");
  long p = long(m.prototype_labels.size());
  if (p < 2) bad(file, "/prototypes/labels", "at least two prototypes expected");
  for (int l : m.prototype_labels) {
    if (l < 0 || l >= int(m.classes.size())) {
      bad(file, "/prototypes/labels", "label " + std::to_string(l) + " is not a class index");
    }
  }
  auto protos = unpack(file, pr.value("vectors", json()), "/prototypes/vectors", {p, k});
  m.mean = Eigen::Map<Eigen::VectorXf>(mean.data(), d);
  m.basis = Eigen::Map<Eigen::Matrix<float, -1, -1, Eigen::RowMajor>>(basis.data(), k, d);
  m.eigenvalues = Eigen::Map<Eigen::VectorXf>(eig.data(), k);
  m.prototypes = Eigen::Map<Eigen::Matrix<float, -1, -1, Eigen::RowMajor>>(protos.data(), p, k);
  m.training = j.value("training", json::object());
  return m;
}

void GlvqModel::save(const fs::path& file) const {
  Eigen::Matrix<float, -1, -1, Eigen::RowMajor> b = basis, pr = prototypes;
  std::vector<float> eig(eigenvalues.data(), eigenvalues.data() + eigenvalues.size());
  json j = {{"format", kFormat},
            {"version", kVersion},
            {"classes", classes},
            {"feature_dim", feature_dim()},
            {"components", components()},
            {"pca",
             {{"mean", pack(mean.data(), {mean.size()})},
              {"eigenvalues", eig},
              {"basis", pack(b.data(), {b.rows(), b.cols()})}}},
            {"prototypes",
             {{"labels", prototype_labels}, {"vectors", pack(pr.data(), {pr.rows(), pr.cols()})}}},
            {"training", training}};
  write_file_atomic(file, j.dump(1) + "\n");
}

GlvqModel train_glvq(const Eigen::MatrixXf& x, const std::vector<int>& y,
                     std::vector<std::string> classes, const GlvqTraining& s) {
  const long d = x.rows(), n = x.cols();
  const int nc = int(classes.size());
  if (n != long(y.size())) throw std::invalid_argument("one label per sample expected");
  if (nc < 2) throw std::invalid_argument("at least two classes are needed");
  if (n < 2) throw std::invalid_argument("at least two samples are needed");
  if (s.components < 1 || s.components > d) {
    throw std::invalid_argument("components " + std::to_string(s.components) + " is outside [1, " +
                                std::to_string(d) + "], the feature size");
  }
  std::vector<std::vector<long>> members(static_cast<std::size_t>(nc));
  for (long i = 0; i < n; ++i) {
    if (y[std::size_t(i)] < 0 || y[std::size_t(i)] >= nc) {
      throw std::invalid_argument("label " + std::to_string(y[std::size_t(i)]) +
                                  " is not a class index");
    }
    members[std::size_t(y[std::size_t(i)])].push_back(i);
  }
  for (int c = 0; c < nc; ++c) {
    if (members[std::size_t(c)].empty()) {
      throw std::invalid_argument("class '" + classes[std::size_t(c)] + "' has no samples");
    }
  }

  // PCA, eq. (1): in double, eigenvalues descending, each eigenvector's sign fixed so that
  // its largest-magnitude entry is positive (the solver may return either sign).
  GlvqModel m;
  m.classes = std::move(classes);
  Eigen::MatrixXd xd = x.cast<double>();
  Eigen::VectorXd mean = xd.rowwise().mean();
  xd.colwise() -= mean;
  Eigen::MatrixXd cov = (xd * xd.transpose()) / double(n - 1);
  Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd> eig(cov);
  const int k = s.components;
  m.mean = mean.cast<float>();
  m.basis.resize(k, d);
  m.eigenvalues.resize(k);
  Eigen::MatrixXd basis(k, d);
  for (int i = 0; i < k; ++i) {
    Eigen::VectorXd v = eig.eigenvectors().col(d - 1 - i);
    Eigen::Index at;
    v.cwiseAbs().maxCoeff(&at);
    if (v(at) < 0) v = -v;
    basis.row(i) = v.transpose();
    m.eigenvalues(i) = float(std::max(0.0, eig.eigenvalues()(d - 1 - i)));
  }
  m.basis = basis.cast<float>();
  // GLVQ runs in double, the model is stored in float. Its updates follow the nearest
  // prototypes, so a rounding difference that flips one winner can lead the whole run to
  // another local optimum; another CPU rounds float products and expf differently (Eigen
  // blocks products by the cache sizes, glibc picks expf per CPU). In double those
  // differences are ~1e-16 instead of ~1e-7, far below any distance gap between prototypes.
  const Eigen::MatrixXd z = basis * xd;  // xd is centred

  // Initial prototypes: distinct random samples of each class (repeated when a class has
  // fewer samples than prototypes).
  SplitMix64 rng(s.seed);
  const int ppc = s.prototypes_per_class;
  Eigen::MatrixXd protos(nc * ppc, k);
  m.prototype_labels.clear();
  for (int c = 0; c < nc; ++c) {
    std::vector<long> pool = members[std::size_t(c)];
    for (int j = 0; j < ppc; ++j) {
      if (pool.empty()) pool = members[std::size_t(c)];
      std::size_t pick = std::size_t(rng.below(pool.size()));
      protos.row(c * ppc + j) = z.col(pool[pick]).transpose();
      pool.erase(pool.begin() + long(pick));
      m.prototype_labels.push_back(c);
    }
  }

  std::vector<long> order(static_cast<std::size_t>(n));
  std::iota(order.begin(), order.end(), 0);
  const double alpha = s.learning_rate;
  for (int epoch = 1; epoch <= s.epochs; ++epoch) {
    for (std::size_t i = order.size(); i > 1; --i) {
      std::swap(order[i - 1], order[std::size_t(rng.below(i))]);
    }
    for (long i : order) {
      auto xi = z.col(i);
      int label = y[std::size_t(i)];
      int w1 = -1, w2 = -1;
      double d1 = std::numeric_limits<double>::infinity(), d2 = d1;
      for (int p = 0; p < protos.rows(); ++p) {
        double dist = (protos.row(p).transpose() - xi).squaredNorm();
        if (m.prototype_labels[std::size_t(p)] == label) {
          if (dist < d1) d1 = dist, w1 = p;
        } else if (dist < d2) {
          d2 = dist, w2 = p;
        }
      }
      double sum = d1 + d2;
      if (sum <= 0) continue;
      double mu = (d1 - d2) / sum;                             // eq. (2)
      double f = 1.0 / (1.0 + std::exp(-mu * double(epoch)));  // eq. (3), t = epoch
      double g = f * (1.0 - f);                                // eq. (4)
      Eigen::VectorXd to1 = xi - protos.row(w1).transpose();
      Eigen::VectorXd to2 = xi - protos.row(w2).transpose();
      protos.row(w1) += (alpha * g * d2 / (sum * sum)) * to1.transpose();  // eq. (5)
      protos.row(w2) -= (alpha * g * d1 / (sum * sum)) * to2.transpose();  // eq. (6)
    }
  }
  m.prototypes = protos.cast<float>();
  const Eigen::MatrixXf zf = m.project(x, k);  // as the pca node will see the samples

  long hits = 0;
  for (long i = 0; i < n; ++i) hits += m.classify(zf.col(i)).label == y[std::size_t(i)];
  std::vector<long> counts;
  for (auto& mem : members) counts.push_back(long(mem.size()));
  m.training = {{"samples", n},
                {"samples_per_class", counts},
                {"components", k},
                {"prototypes_per_class", ppc},
                {"epochs", s.epochs},
                {"learning_rate", s.learning_rate},
                {"seed", s.seed},
                {"train_accuracy", double(hits) / double(n)},
                {"explained_variance",
                 double(m.eigenvalues.sum()) / std::max(1e-30, eig.eigenvalues().sum())}};
  return m;
}

}  // namespace kestrel::vision
