// DescppEnhancer: Desc++ descriptor enhancement for ORB-SLAM2/3 through ONNX Runtime.
//
// Takes the keypoints and packed ORB descriptors of one image (as ORBextractor returns them)
// and returns enhanced descriptors of the same format (CV_8UC1, N x 32), in the same order, so
// the rest of ORB-SLAM (Hamming matchers, DBoW2 with a retrained vocabulary) is unchanged.
// The model is exported with `descpp export --preset orb --format onnx --out descpp_orb.onnx`.
#pragma once

#include <memory>
#include <string>
#include <vector>

#include <onnxruntime_cxx_api.h>
#include <opencv2/core.hpp>

namespace descpp {

class DescppEnhancer {
 public:
  // threads: intra-op threads of ONNX Runtime (0 = its default).
  explicit DescppEnhancer(const std::string& onnx_path, int threads = 0);

  // keypoints: level-0 pixel coordinates, size = 31 * scale factor^octave, angle in degrees
  // (ORB-SLAM's conventions). descriptors: N x 32 CV_8UC1. Returns N x 32 CV_8UC1.
  cv::Mat Enhance(const std::vector<cv::KeyPoint>& keypoints, const cv::Mat& descriptors,
                  int image_width, int image_height);

 private:
  Ort::Env env_;
  Ort::SessionOptions options_;
  std::unique_ptr<Ort::Session> session_;
};

// Z-order (Morton) permutation of keypoints, 32 bits per axis, stable: sorted[i] = kps[perm[i]].
std::vector<int> ZOrderPermutation(const std::vector<cv::KeyPoint>& keypoints);

}  // namespace descpp
