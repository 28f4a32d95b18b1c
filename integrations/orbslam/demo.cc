// descpp_enhance_demo MODEL IMAGE: ORB on an image, enhanced, and the Hamming distance of the
// first descriptor before and after (a smoke test for the kit).
#include <iostream>

#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>

#include "DescppEnhancer.h"

int main(int argc, char** argv) {
  if (argc != 3) {
    std::cerr << "usage: " << argv[0] << " MODEL IMAGE\n";
    return 2;
  }
  cv::Mat img = cv::imread(argv[2], cv::IMREAD_GRAYSCALE);
  if (img.empty()) {
    std::cerr << "cannot read " << argv[2] << "\n";
    return 1;
  }
  std::vector<cv::KeyPoint> kps;
  cv::Mat desc;
  cv::ORB::create(1000, 1.2f, 8)->detectAndCompute(img, cv::noArray(), kps, desc);
  descpp::DescppEnhancer enhancer(argv[1]);
  cv::Mat enhanced = enhancer.Enhance(kps, desc, img.cols, img.rows);
  std::cout << kps.size() << " keypoints; first descriptor changed by "
            << (kps.empty() ? 0 : cv::norm(desc.row(0), enhanced.row(0), cv::NORM_HAMMING)) << " bits\n";
  return 0;
}
