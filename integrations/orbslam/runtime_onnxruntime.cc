// DescppEnhancer's network in ONNX Runtime: an ONNX file written by
// `descpp export --preset orb --format onnx` (inputs "descriptors", "keypoints"; output "enhanced").
// Built with -DDESCPP_RUNTIME=onnxruntime -DONNXRUNTIME_ROOT=<its C++ release folder>.
#include <algorithm>
#include <stdexcept>
#include <string>

#include <onnxruntime_cxx_api.h>

#include "network.h"

namespace descpp {
namespace {

class OrtNetwork : public Network {
 public:
  OrtNetwork(const std::string& path, int threads) : env_(ORT_LOGGING_LEVEL_WARNING, "descpp") {
    if (threads > 0) options_.SetIntraOpNumThreads(threads);
    options_.SetGraphOptimizationLevel(GraphOptimizationLevel::ORT_ENABLE_ALL);
    try {
      session_ = std::make_unique<Ort::Session>(env_, path.c_str(), options_);
    } catch (const Ort::Exception& e) {
      throw std::runtime_error("DescppEnhancer: '" + path + "' is not an ONNX Desc++ model (" + e.what() + ")");
    }
  }

  void Run(const float* descriptors, const float* geometry, int n, float* out) override {
    Ort::MemoryInfo mem = Ort::MemoryInfo::CreateCpu(OrtArenaAllocator, OrtMemTypeDefault);
    const int64_t dshape[2] = {n, kBits}, gshape[2] = {n, kGeometry};
    Ort::Value inputs[2] = {
        Ort::Value::CreateTensor<float>(mem, const_cast<float*>(descriptors), static_cast<size_t>(n) * kBits, dshape, 2),
        Ort::Value::CreateTensor<float>(mem, const_cast<float*>(geometry), static_cast<size_t>(n) * kGeometry, gshape, 2)};
    const char* in_names[2] = {"descriptors", "keypoints"};
    const char* out_names[1] = {"enhanced"};
    auto result = session_->Run(Ort::RunOptions{nullptr}, in_names, inputs, 2, out_names, 1);
    const auto shape = result[0].GetTensorTypeAndShapeInfo().GetShape();
    if (shape.size() != 2 || shape[1] != kBits) {
      throw std::runtime_error("DescppEnhancer: the ONNX model does not output 256-bit descriptors (orb preset)");
    }
    const float* y = result[0].GetTensorData<float>();
    std::copy(y, y + static_cast<size_t>(n) * kBits, out);
  }

 private:
  Ort::Env env_;
  Ort::SessionOptions options_;
  std::unique_ptr<Ort::Session> session_;
};

}  // namespace

std::unique_ptr<Network> LoadNetwork(const std::string& model_path, int threads) {
  return std::make_unique<OrtNetwork>(model_path, threads);
}

const char* RuntimeName() { return "onnxruntime"; }

}  // namespace descpp
