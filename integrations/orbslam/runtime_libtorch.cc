// DescppEnhancer's network in LibTorch: a TorchScript file written by
// `descpp export --preset orb --format torchscript` (its Mamba branches call descpp::mamba_conv_silu
// and descpp::mamba_scan_gated, which mamba_ops.cc registers).
#include <algorithm>
#include <cstring>
#include <stdexcept>
#include <string>

#include <ATen/Context.h>
#include <ATen/Parallel.h>
#include <torch/script.h>

#include "network.h"

namespace descpp {
namespace {

std::string FirstLine(const std::string& s) { return s.substr(0, s.find('\n')); }

class TorchNetwork : public Network {
 public:
  TorchNetwork(const std::string& path, int threads) {
    if (threads > 0) at::set_num_threads(threads);
    // An int8 file's weights are packed when it loads, for the engine set then: oneDNN where LibTorch
    // has it, as descpp.model.quantized packs them in Python (the same kernels, the same bits).
    const auto& engines = at::globalContext().supportedQEngines();
    if (std::find(engines.begin(), engines.end(), at::QEngine::ONEDNN) != engines.end()) {
      at::globalContext().setQEngine(at::QEngine::ONEDNN);
    }
    try {
      module_ = torch::jit::load(path, torch::kCPU);
    } catch (const c10::Error& e) {
      throw std::runtime_error("DescppEnhancer: '" + path + "' is not a TorchScript Desc++ model (" +
                               FirstLine(e.what_without_backtrace()) + ")");
    }
    module_.eval();
    // One probe keypoint: a model of another preset (SIFT: 128-d) fails here, not on the first frame.
    float d[kBits], g[kGeometry] = {0.f, 0.f, 1.f, 0.f};
    for (float& v : d) v = 1.f;
    at::Tensor probe;
    try {
      probe = Forward(d, g, 1);
    } catch (const std::exception& e) {  // c10::Error or the interpreter's JITException
      throw std::runtime_error("DescppEnhancer: '" + path + "' does not run as an ORB Desc++ model "
                               "(256 bits and 4 geometry columns in): " + FirstLine(e.what()));
    }
    if (probe.dim() != 2 || probe.size(1) != kBits) {
      throw std::runtime_error("DescppEnhancer: '" + path + "' outputs " + std::to_string(probe.size(-1)) +
                               "-d descriptors; the kit needs an ORB Desc++ model (256 bits)");
    }
  }

  void Run(const float* descriptors, const float* geometry, int n, float* out) override {
    at::Tensor y = Forward(descriptors, geometry, n);
    std::memcpy(out, y.data_ptr<float>(), sizeof(float) * static_cast<size_t>(n) * kBits);
  }

 private:
  at::Tensor Forward(const float* descriptors, const float* geometry, int n) {
    c10::InferenceMode guard;
    // from_blob does not copy; the network reads the inputs and never writes them.
    auto opts = torch::TensorOptions().dtype(torch::kFloat32);
    at::Tensor d = torch::from_blob(const_cast<float*>(descriptors), {n, kBits}, opts);
    at::Tensor g = torch::from_blob(const_cast<float*>(geometry), {n, kGeometry}, opts);
    return module_.forward({d, g}).toTensor().to(torch::kFloat32).contiguous();
  }

  torch::jit::Module module_;
};

}  // namespace

std::unique_ptr<Network> LoadNetwork(const std::string& model_path, int threads) {
  return std::make_unique<TorchNetwork>(model_path, threads);
}

const char* RuntimeName() { return "libtorch"; }

}  // namespace descpp
