// descpp_latency MODEL FIXTURE_DIR [threads] [repeats]: median milliseconds of one
// DescppEnhancer::Enhance call (Z-order, packing and the network) at N = 1000 and 2000, as JSON.
#include <algorithm>
#include <chrono>
#include <iostream>
#include <string>
#include <vector>

#include "DescppEnhancer.h"
#include "fixtures.h"

int main(int argc, char** argv) {
  if (argc < 3) {
    std::cerr << "usage: " << argv[0] << " MODEL FIXTURE_DIR [threads] [repeats]\n";
    return 2;
  }
  const int threads = argc > 3 ? std::stoi(argv[3]) : 0, repeats = argc > 4 ? std::stoi(argv[4]) : 15;
  descpp::DescppEnhancer enhancer(argv[1], threads);
  std::cout << "{\"runtime\": \"" << descpp::DescppEnhancer::Runtime() << "\"";
  for (int n : {1000, 2000}) {
    const auto c = descpp_test::ReadOrbCase(std::string(argv[2]) + "/orb_" + std::to_string(n) + ".bin");
    std::vector<double> ms;
    for (int r = 0; r < repeats + 5; ++r) {
      const auto t0 = std::chrono::steady_clock::now();
      cv::Mat out = enhancer.Enhance(c.keypoints, c.raw, c.width, c.height);
      const auto t1 = std::chrono::steady_clock::now();
      if (r >= 5) ms.push_back(std::chrono::duration<double, std::milli>(t1 - t0).count());  // 5 warm-up calls: TorchScript profiles its first runs
    }
    std::nth_element(ms.begin(), ms.begin() + ms.size() / 2, ms.end());
    std::cout << ", \"" << n << "\": " << ms[ms.size() / 2];
  }
  std::cout << "}\n";
  return 0;
}
