// Readers of the files tests/make_fixtures.py writes (shared by the tests and the latency tool).
#pragma once

#include <cstdint>
#include <fstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <opencv2/core.hpp>

namespace descpp_test {

struct OrbCase {
  int width = 0, height = 0;
  std::vector<cv::KeyPoint> keypoints;
  cv::Mat raw, expected;  // N x 32 CV_8UC1
};

template <typename T>
void ReadInto(std::ifstream& f, T* data, size_t count, const std::string& path) {
  f.read(reinterpret_cast<char*>(data), static_cast<std::streamsize>(sizeof(T) * count));
  if (!f) throw std::runtime_error("truncated fixture " + path);
}

inline OrbCase ReadOrbCase(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw std::runtime_error("cannot open fixture " + path + " (run tests/make_fixtures.py)");
  int32_t head[3];
  ReadInto(f, head, 3, path);
  OrbCase c;
  const int n = head[0];
  c.width = head[1];
  c.height = head[2];
  std::vector<float> kp(static_cast<size_t>(n) * 4);
  ReadInto(f, kp.data(), kp.size(), path);
  for (int i = 0; i < n; ++i) {
    c.keypoints.emplace_back(kp[i * 4], kp[i * 4 + 1], kp[i * 4 + 2], kp[i * 4 + 3]);
  }
  c.raw = cv::Mat(n, 32, CV_8UC1);
  c.expected = cv::Mat(n, 32, CV_8UC1);
  if (n > 0) {
    ReadInto(f, c.raw.data, static_cast<size_t>(n) * 32, path);
    ReadInto(f, c.expected.data, static_cast<size_t>(n) * 32, path);
  }
  return c;
}

// Fraction of equal bits between two N x 32 CV_8UC1 matrices, row by row (1 when both are empty).
inline double BitAgreement(const cv::Mat& a, const cv::Mat& b) {
  if (a.rows == 0) return 1.0;
  return 1.0 - cv::norm(a, b, cv::NORM_HAMMING) / (256.0 * a.rows);
}

}  // namespace descpp_test
