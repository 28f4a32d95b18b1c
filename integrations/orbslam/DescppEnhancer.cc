// The runtime-independent half of DescppEnhancer: input checks, Z-order, the network's input
// encoding and the packing of its output. Mirrors descpp.api.prepare_inputs / Enhancer.enhance.
#include "DescppEnhancer.h"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <fstream>
#include <numeric>
#include <stdexcept>

#include "network.h"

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

namespace {

// Every runtime gets a readable path: a missing file says so instead of a runtime's parse error.
const std::string& Readable(const std::string& path) {
  if (!std::ifstream(path, std::ios::binary).good()) {
    throw std::runtime_error("DescppEnhancer: cannot read model file '" + path + "'");
  }
  return path;
}

}  // namespace

DescppEnhancer::DescppEnhancer(const std::string& model_path, int threads)
    : net_(LoadNetwork(Readable(model_path), threads)) {}

DescppEnhancer::~DescppEnhancer() = default;
DescppEnhancer::DescppEnhancer(DescppEnhancer&&) noexcept = default;
DescppEnhancer& DescppEnhancer::operator=(DescppEnhancer&&) noexcept = default;

const char* DescppEnhancer::Runtime() { return RuntimeName(); }

cv::Mat DescppEnhancer::Enhance(const std::vector<cv::KeyPoint>& keypoints, const cv::Mat& descriptors,
                                int image_width, int image_height) const {
  const int n = static_cast<int>(keypoints.size());
  if (n > 0 || !descriptors.empty()) {
    if (descriptors.type() != CV_8UC1) {
      throw std::invalid_argument("DescppEnhancer: descriptors must be CV_8UC1 (packed ORB bits), got type " +
                                  std::to_string(descriptors.type()));
    }
    if (descriptors.cols != 32 || descriptors.rows != n) {
      throw std::invalid_argument("DescppEnhancer: descriptors must be N x 32 with N = " + std::to_string(n) +
                                  " keypoints, got " + std::to_string(descriptors.rows) + " x " +
                                  std::to_string(descriptors.cols));
    }
  }
  if (image_width <= 0 || image_height <= 0) {
    throw std::invalid_argument("DescppEnhancer: image size must be positive, got " + std::to_string(image_width) +
                                " x " + std::to_string(image_height));
  }
  cv::Mat out(n, 32, CV_8UC1);
  if (n == 0) return out;

  const std::vector<int> perm = ZOrderPermutation(keypoints);
  const float cx = image_width / 2.0f, cy = image_height / 2.0f;
  const float norm = 0.7f * static_cast<float>(std::max(image_width, image_height));
  std::vector<float> desc(static_cast<size_t>(n) * kBits), geo(static_cast<size_t>(n) * kGeometry);
  for (int r = 0; r < n; ++r) {
    const int i = perm[r];
    const uint8_t* row = descriptors.ptr<uint8_t>(i);
    for (int b = 0; b < kBits; ++b) {  // OpenCV bit order: bit b is bit (b % 8) of byte b / 8
      desc[static_cast<size_t>(r) * kBits + b] = ((row[b >> 3] >> (b & 7)) & 1) ? 1.0f : -1.0f;
    }
    const cv::KeyPoint& kp = keypoints[i];
    float* g = &geo[static_cast<size_t>(r) * kGeometry];
    g[0] = (kp.pt.x - cx) / norm;
    g[1] = (kp.pt.y - cy) / norm;
    g[2] = kp.size / 31.0f;
    g[3] = kp.angle * kPi / 180.0f;
  }

  std::vector<float> enhanced(static_cast<size_t>(n) * kBits);
  net_->Run(desc.data(), geo.data(), n, enhanced.data());

  for (int r = 0; r < n; ++r) {  // pack by sign (>= 0 -> 1) and undo the Z-order
    uint8_t* row = out.ptr<uint8_t>(perm[r]);
    const float* e = &enhanced[static_cast<size_t>(r) * kBits];
    for (int byte = 0; byte < 32; ++byte) {
      uint8_t v = 0;
      for (int bit = 0; bit < 8; ++bit) {
        if (e[byte * 8 + bit] >= 0.0f) v |= static_cast<uint8_t>(1u << bit);
      }
      row[byte] = v;
    }
  }
  return out;
}

}  // namespace descpp
