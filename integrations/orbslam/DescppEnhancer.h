// DescppEnhancer: Desc++ descriptor enhancement for ORB-SLAM2/3.
//
// Takes the keypoints and packed ORB descriptors of one image (as ORBextractor returns them) and
// returns enhanced descriptors of the same format (CV_8UC1, N x 32), in the same order, so the rest
// of ORB-SLAM (Hamming matchers, DBoW2 with a retrained vocabulary) is unchanged.
//
// The network runs in the runtime chosen at configure time (CMake option DESCPP_RUNTIME):
//   libtorch     a TorchScript file: descpp export --preset orb --format torchscript --out descpp_orb.pt
//                (the library registers the compiled scan operator the file calls);
//   onnxruntime  an ONNX file:       descpp export --preset orb --format onnx --out descpp_orb.onnx
#pragma once

#include <memory>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

namespace descpp {

class Network;  // the runtime behind the enhancer (network.h)

class DescppEnhancer {
 public:
  // Loads the exported model. threads: intra-op threads of the runtime (0 = its default; LibTorch's
  // setting is process-wide). Throws std::runtime_error naming the file when it cannot be read or
  // is not an ORB (256-bit) Desc++ model.
  explicit DescppEnhancer(const std::string& model_path, int threads = 0);
  ~DescppEnhancer();
  DescppEnhancer(DescppEnhancer&&) noexcept;
  DescppEnhancer& operator=(DescppEnhancer&&) noexcept;

  // keypoints: level-0 pixel coordinates, size = 31 * scale factor^octave, angle in degrees
  // (ORB-SLAM's conventions, distorted image). descriptors: N x 32 CV_8UC1 (OpenCV's bit order).
  // Returns N x 32 CV_8UC1, row i enhancing row i. Throws std::invalid_argument on a descriptor
  // matrix of another type or size, or a non-positive image size. N = 0 returns a 0 x 32 matrix.
  cv::Mat Enhance(const std::vector<cv::KeyPoint>& keypoints, const cv::Mat& descriptors,
                  int image_width, int image_height) const;

  // "libtorch" or "onnxruntime".
  static const char* Runtime();

 private:
  std::unique_ptr<Network> net_;
};

// Z-order (Morton) permutation of keypoints, 32 bits per axis, stable: sorted[i] = kps[perm[i]].
std::vector<int> ZOrderPermutation(const std::vector<cv::KeyPoint>& keypoints);

}  // namespace descpp
