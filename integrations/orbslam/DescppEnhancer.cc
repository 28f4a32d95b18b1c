#include "DescppEnhancer.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <stdexcept>

namespace descpp {
namespace {

uint64_t SpreadBits(uint64_t v) {
  v &= 0xFFFFFFFFull;
  v = (v | (v << 16)) & 0x0000FFFF0000FFFFull;
  v = (v | (v << 8)) & 0x00FF00FF00FF00FFull;
  v = (v | (v << 4)) & 0x0F0F0F0F0F0F0F0Full;
  v = (v | (v << 2)) & 0x3333333333333333ull;
  v = (v | (v << 1)) & 0x5555555555555555ull;
  return v;
}

uint64_t Quantise(float c) {
  double q = std::floor(static_cast<double>(c));
  return q <= 0 ? 0 : static_cast<uint64_t>(std::min(q, 4294967295.0));
}

constexpr float kPi = 3.14159265358979323846f;

}  // namespace

std::vector<int> ZOrderPermutation(const std::vector<cv::KeyPoint>& keypoints) {
  std::vector<uint64_t> codes(keypoints.size());
  for (size_t i = 0; i < keypoints.size(); ++i) {
    codes[i] = SpreadBits(Quantise(keypoints[i].pt.x)) | (SpreadBits(Quantise(keypoints[i].pt.y)) << 1);
  }
  std::vector<int> perm(keypoints.size());
  std::iota(perm.begin(), perm.end(), 0);
  std::stable_sort(perm.begin(), perm.end(), [&](int a, int b) { return codes[a] < codes[b]; });
  return perm;
}

DescppEnhancer::DescppEnhancer(const std::string& onnx_path, int threads)
    : env_(ORT_LOGGING_LEVEL_WARNING, "descpp") {
  if (threads > 0) options_.SetIntraOpNumThreads(threads);
  options_.SetGraphOptimizationLevel(GraphOptimizationLevel::ORT_ENABLE_ALL);
  session_ = std::make_unique<Ort::Session>(env_, onnx_path.c_str(), options_);
}

cv::Mat DescppEnhancer::Enhance(const std::vector<cv::KeyPoint>& keypoints, const cv::Mat& descriptors,
                                int image_width, int image_height) {
  const int n = static_cast<int>(keypoints.size());
  if (descriptors.type() != CV_8UC1 || descriptors.cols != 32 || descriptors.rows != n) {
    throw std::invalid_argument("DescppEnhancer: descriptors must be N x 32 CV_8UC1 (one row per keypoint)");
  }
  cv::Mat out(n, 32, CV_8UC1);
  if (n == 0) return out;

  const std::vector<int> perm = ZOrderPermutation(keypoints);
  const float cx = image_width / 2.0f, cy = image_height / 2.0f;
  const float norm = 0.7f * static_cast<float>(std::max(image_width, image_height));
  std::vector<float> desc(static_cast<size_t>(n) * 256), geo(static_cast<size_t>(n) * 4);
  for (int r = 0; r < n; ++r) {
    const int i = perm[r];
    const uint8_t* row = descriptors.ptr<uint8_t>(i);
    for (int b = 0; b < 256; ++b) {  // OpenCV bit order: bit b is bit (b % 8) of byte b / 8
      desc[static_cast<size_t>(r) * 256 + b] = ((row[b >> 3] >> (b & 7)) & 1) ? 1.0f : -1.0f;
    }
    const cv::KeyPoint& kp = keypoints[i];
    geo[r * 4 + 0] = (kp.pt.x - cx) / norm;
    geo[r * 4 + 1] = (kp.pt.y - cy) / norm;
    geo[r * 4 + 2] = kp.size / 31.0f;
    geo[r * 4 + 3] = kp.angle * kPi / 180.0f;
  }

  Ort::MemoryInfo mem = Ort::MemoryInfo::CreateCpu(OrtArenaAllocator, OrtMemTypeDefault);
  const int64_t dshape[2] = {n, 256}, gshape[2] = {n, 4};
  Ort::Value inputs[2] = {
      Ort::Value::CreateTensor<float>(mem, desc.data(), desc.size(), dshape, 2),
      Ort::Value::CreateTensor<float>(mem, geo.data(), geo.size(), gshape, 2)};
  const char* in_names[2] = {"descriptors", "keypoints"};
  const char* out_names[1] = {"enhanced"};
  auto result = session_->Run(Ort::RunOptions{nullptr}, in_names, inputs, 2, out_names, 1);
  const float* enhanced = result[0].GetTensorData<float>();

  for (int r = 0; r < n; ++r) {  // pack by sign (>= 0 -> 1) and undo the Z-order
    uint8_t* row = out.ptr<uint8_t>(perm[r]);
    for (int byte = 0; byte < 32; ++byte) {
      uint8_t v = 0;
      for (int bit = 0; bit < 8; ++bit) {
        if (enhanced[static_cast<size_t>(r) * 256 + byte * 8 + bit] >= 0.0f) v |= static_cast<uint8_t>(1u << bit);
      }
      row[byte] = v;
    }
  }
  return out;
}

}  // namespace descpp
