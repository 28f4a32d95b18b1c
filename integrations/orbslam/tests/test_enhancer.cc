// C++ tests of the kit (ctest): the scan operator against the Python reference scan, the enhancer
// against descpp.Enhancer on the same keypoints, and the errors of bad input.
//   test_enhancer FIXTURE_DIR scan|parity|parity_int8|errors
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <functional>
#include <iostream>
#include <stdexcept>
#include <string>
#include <vector>

#include <torch/torch.h>

#include "DescppEnhancer.h"
#include "fixtures.h"

namespace {

int failures = 0;

void Expect(bool ok, const std::string& what) {
  std::cout << (ok ? "ok    " : "FAIL  ") << what << "\n";
  if (!ok) ++failures;
}

// Runs f, expects an exception of type E whose message contains `needle`.
template <typename E>
void ExpectThrows(const std::function<void()>& f, const std::string& needle, const std::string& what) {
  try {
    f();
  } catch (const E& e) {
    const std::string msg = e.what();
    Expect(msg.find(needle) != std::string::npos, what + " -> \"" + msg + "\"");
    return;
  } catch (const std::exception& e) {
    Expect(false, what + " threw another exception: " + e.what());
    return;
  }
  Expect(false, what + " did not throw");
}

void TestScan(const std::string& dir) {
  const std::string path = dir + "/scan.bin";
  std::ifstream f(path, std::ios::binary);
  int32_t dims[4];
  descpp_test::ReadInto(f, dims, 4, path);
  const int64_t bt = dims[0], l = dims[1], e = dims[2], s = dims[3];
  auto read = [&](std::vector<int64_t> shape) {
    at::Tensor t = torch::empty(shape, torch::kFloat32);
    descpp_test::ReadInto(f, t.data_ptr<float>(), static_cast<size_t>(t.numel()), path);
    return t;
  };
  at::Tensor u = read({bt, l, e}), delta = read({bt, l, e}), A = read({e, s});
  at::Tensor B = read({bt, l, s}), C = read({bt, l, s}), D = read({e}), ref = read({bt, l, e});
  auto op = c10::Dispatcher::singleton().findSchemaOrThrow("descpp::selective_scan", "").typed<
      at::Tensor(const at::Tensor&, const at::Tensor&, const at::Tensor&, const at::Tensor&, const at::Tensor&,
                 const at::Tensor&)>();
  at::Tensor y = op.call(u, delta, A, B, C, D);
  const double err = (y - ref).abs().max().item<double>();
  Expect(err < 1e-4, "descpp::selective_scan equals the reference scan (max abs " + std::to_string(err) + ")");
  // Non-contiguous inputs (what transposes inside the network hand over) give the same result.
  at::Tensor y2 = op.call(u.transpose(1, 2).contiguous().transpose(1, 2), delta, A, B, C, D);
  Expect(torch::equal(y, y2), "descpp::selective_scan accepts non-contiguous inputs");
}

// The exported model (fp32, or int8 linear layers: ``descpp export --dtype int8``) gives the bits
// of descpp.Enhancer in the same dtype.
void TestParity(const std::string& dir, const std::string& model, const std::string& cases) {
  descpp::DescppEnhancer enhancer(dir + "/" + model);
  Expect(std::string(descpp::DescppEnhancer::Runtime()) == "libtorch", "runtime is libtorch");
  for (int n : {0, 1, 1000, 3000}) {
    const auto c = descpp_test::ReadOrbCase(dir + "/" + cases + std::to_string(n) + ".bin");
    const cv::Mat out = enhancer.Enhance(c.keypoints, c.raw, c.width, c.height);
    const bool shape = out.rows == n && out.cols == 32 && out.type() == CV_8UC1;
    Expect(shape, "N = " + std::to_string(n) + ": output is N x 32 CV_8UC1");
    if (!shape) continue;
    const double agree = descpp_test::BitAgreement(out, c.expected);
    Expect(agree >= 0.995, "N = " + std::to_string(n) + ": bits equal to Python's: " + std::to_string(agree));
    if (n >= 1000) {  // the network changed the descriptors, and each row stayed with its keypoint
      const double vs_raw = descpp_test::BitAgreement(out, c.raw);
      Expect(vs_raw < agree, "N = " + std::to_string(n) + ": output differs from the raw bits (agreement " +
                                 std::to_string(vs_raw) + ")");
      int worst = 256;
      for (int i = 0; i < n; ++i) {
        worst = std::min(worst, 256 - static_cast<int>(cv::norm(out.row(i), c.expected.row(i), cv::NORM_HAMMING)));
      }
      Expect(worst >= 240, "N = " + std::to_string(n) + ": every row matches its own keypoint's (worst " +
                               std::to_string(worst) + " of 256 bits)");
    }
  }
}

void TestErrors(const std::string& dir) {
  descpp::DescppEnhancer enhancer(dir + "/descpp_orb.pt");
  const auto c = descpp_test::ReadOrbCase(dir + "/orb_1000.bin");
  cv::Mat as_float;
  c.raw.convertTo(as_float, CV_32F);
  ExpectThrows<std::invalid_argument>([&] { enhancer.Enhance(c.keypoints, as_float, c.width, c.height); },
                                      "CV_8UC1", "CV_32F descriptors");
  ExpectThrows<std::invalid_argument>(
      [&] { enhancer.Enhance(c.keypoints, c.raw.colRange(0, 31).clone(), c.width, c.height); }, "N x 32",
      "31-byte descriptors");
  ExpectThrows<std::invalid_argument>(
      [&] { enhancer.Enhance(c.keypoints, c.raw.rowRange(0, 999).clone(), c.width, c.height); }, "N = 1000",
      "fewer descriptor rows than keypoints");
  ExpectThrows<std::invalid_argument>([&] { enhancer.Enhance(c.keypoints, c.raw, 0, c.height); }, "image size",
                                      "zero image width");
  const cv::Mat empty = enhancer.Enhance({}, cv::Mat(), c.width, c.height);
  Expect(empty.rows == 0 && empty.cols == 32 && empty.type() == CV_8UC1, "no keypoints, empty Mat -> 0 x 32");

  ExpectThrows<std::runtime_error>([&] { descpp::DescppEnhancer(dir + "/no_such_model.pt"); }, "cannot read model file",
                                   "missing model file");
  ExpectThrows<std::runtime_error>([&] { descpp::DescppEnhancer sift(dir + "/sift.pt"); }, "ORB Desc++ model",
                                   "a SIFT model");
  const std::string junk = dir + "/junk_model.pt";
  std::ofstream(junk) << "not a model";
  ExpectThrows<std::runtime_error>([&] { descpp::DescppEnhancer bad(junk); }, "is not a TorchScript Desc++ model",
                                   "file that is not a model");
  std::remove(junk.c_str());
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::cerr << "usage: " << argv[0] << " FIXTURE_DIR scan|parity|parity_int8|errors\n";
    return 2;
  }
  const std::string dir = argv[1], which = argv[2];
  try {
    if (which == "scan") TestScan(dir);
    else if (which == "parity") TestParity(dir, "descpp_orb.pt", "orb_");
    else if (which == "parity_int8") TestParity(dir, "descpp_orb_int8.pt", "orb_int8_");
    else if (which == "errors") TestErrors(dir);
    else throw std::invalid_argument("unknown test " + which);
  } catch (const std::exception& e) {
    std::cout << "FAIL  uncaught exception: " << e.what() << "\n";
    return 1;
  }
  return failures == 0 ? 0 : 1;
}
