// The runtime interface behind DescppEnhancer: one source file per runtime implements it
// (runtime_libtorch.cc, runtime_onnxruntime.cc); CMake compiles the one DESCPP_RUNTIME names.
#pragma once

#include <memory>
#include <string>

namespace descpp {

class Network {
 public:
  virtual ~Network() = default;
  // descriptors: n x 256 floats (+-1 bits), geometry: n x 4 (normalised x, y, size / 31, angle in
  // radians), both row-major in Z-order, n >= 1. Writes the n x 256 network outputs (tanh values)
  // to out.
  virtual void Run(const float* descriptors, const float* geometry, int n, float* out) = 0;
};

// Loads an exported model from a readable file; throws std::runtime_error naming the file when that fails.
std::unique_ptr<Network> LoadNetwork(const std::string& model_path, int threads);

const char* RuntimeName();

constexpr int kBits = 256;
constexpr int kGeometry = 4;

}  // namespace descpp
