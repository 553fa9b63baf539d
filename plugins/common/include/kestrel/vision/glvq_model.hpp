// A PCA projection and a GLVQ prototype set in one model file (schemas/glvq_model.schema.json).
//
// PCA as in the AR.Drone paper, eq. (1): covariance of the training features, its eigen
// decomposition, eigenvectors sorted by eigenvalue, the first k kept. GLVQ as Sato & Yamada
// (1995) and the paper's eq. (2)-(6).
#pragma once

#include <Eigen/Core>
#include <cstdint>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

namespace kestrel::vision {

/// What GLVQ says about one sample.
struct Verdict {
  int label = -1;  ///< class of the nearest prototype
  float d1 = 0;    ///< squared distance to the nearest prototype
  float d2 = 0;    ///< squared distance to the nearest prototype of another class
  float mu = 0;    ///< (d1 - d2) / (d1 + d2): -1 on a prototype, 0 on the border
};

/// The model `pca` and `glvq` load and `glvq_train` writes.
struct GlvqModel {
  std::vector<std::string> classes;   ///< class names, sorted; labels index this list
  Eigen::VectorXf mean;               ///< feature mean (d)
  Eigen::MatrixXf basis;              ///< k x d, rows are eigenvectors, largest first
  Eigen::VectorXf eigenvalues;        ///< k, descending
  Eigen::MatrixXf prototypes;         ///< p x k, one prototype per row
  std::vector<int> prototype_labels;  ///< p, each an index into `classes`
  nlohmann::json training;            ///< how it was trained (params, sample counts)

  int feature_dim() const { return int(mean.size()); }
  int components() const { return int(basis.rows()); }
  /// Index of class `name`, or -1.
  int class_index(const std::string& name) const;

  /// Projects each column of `x` (d x n) onto the first `k` components: k x n.
  Eigen::MatrixXf project(const Eigen::MatrixXf& x, int k) const;
  /// Nearest prototype of the projected sample `z` (k = prototypes.cols()).
  Verdict classify(const Eigen::Ref<const Eigen::VectorXf>& z) const;

  /// Reads a model file; throws kestrel::Error(kIo) naming the file and what is wrong.
  static GlvqModel load(const std::filesystem::path& file);
  /// Writes the model with write_file_atomic (part file, fsync, rename), so a failed write
  /// never leaves a half-written model; kestrel::Error(kIo) names the file and strerror.
  /// Byte-identical for identical models.
  void save(const std::filesystem::path& file) const;
};

/// GLVQ training settings (glvq_train's params).
struct GlvqTraining {
  int components = 200;  ///< PCA components kept (<= feature dim)
  int prototypes_per_class = 4;
  int epochs = 50;
  double learning_rate = 0.5;  ///< alpha of eq. (5)-(6)
  std::uint64_t seed = 1;
};

/// Fits PCA on the columns of `x` (d x n), then trains GLVQ on the projected samples with
/// labels `y` (indices into `classes`). Deterministic for a given seed: the random choices
/// (initial prototypes, sample order) come from a fixed generator, not the C++ library's
/// distributions. Throws std::invalid_argument on inconsistent input.
GlvqModel train_glvq(const Eigen::MatrixXf& x, const std::vector<int>& y,
                     std::vector<std::string> classes, const GlvqTraining& settings);

}  // namespace kestrel::vision
