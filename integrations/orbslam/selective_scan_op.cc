// descpp::selective_scan for LibTorch: the Mamba-1 selective scan (forward only, float32, CPU)
//   h_t = exp(delta_t * A) * h_{t-1} + delta_t * B_t * u_t,   y_t = <C_t, h_t> + D * u_t
// u, delta (Bt, L, E); A (E, S); B, C (Bt, L, S); D (E,) -> y (Bt, L, E).
// TorchScript files exported with `--scan op` call it by name; the same kernel as descpp's numba
// backend (one state vector per (batch, channel), a polynomial exp the compiler vectorises).
#include <ATen/Parallel.h>
#include <torch/library.h>
#include <torch/torch.h>

#include <cmath>
#include <cstdint>
#include <cstring>

namespace {

// exp(x) for x <= 0 (delta > 0, A < 0): 2^n * p(r), |r| <= ln2 / 2 (Cephes' expf polynomial).
inline float ExpNonPositive(float x) {
  x = x < -87.0f ? -87.0f : x;
  const float n = std::floor(x * 1.4426950408889634f + 0.5f);
  const float r = x - n * 0.693359375f - n * -2.12194440e-4f;
  float p = 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * r * r + r + 1.0f;
  const int32_t bits = static_cast<int32_t>(n + 127.0f) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return p * scale;
}

// One (batch, channel) sequence: u, dt, y (L,) contiguous; a (S,); B, C (L, S). NS > 0 fixes the
// state size at compile time (the state then lives in registers), NS = 0 takes it from ns.
template <int NS>
void ScanSequence(const float* u, const float* dt, const float* a, const float* B, const float* C, float d,
                  int64_t nl, int64_t ns, float* y) {
  constexpr int kMax = NS > 0 ? NS : 64;
  const int64_t n_state = NS > 0 ? NS : ns;
  float h[kMax] = {0.0f};
  for (int64_t t = 0; t < nl; ++t) {
    const float dte = dt[t], ute = u[t];
    const float* bt = B + t * n_state;
    const float* ct = C + t * n_state;
    float acc = 0.0f;
#pragma omp simd reduction(+ : acc)
    for (int64_t s = 0; s < n_state; ++s) {
      h[s] = ExpNonPositive(dte * a[s]) * h[s] + dte * bt[s] * ute;
      acc += ct[s] * h[s];
    }
    y[t] = acc + d * ute;
  }
}

at::Tensor SelectiveScanCpu(const at::Tensor& u_in, const at::Tensor& delta_in, const at::Tensor& A_in,
                            const at::Tensor& B_in, const at::Tensor& C_in, const at::Tensor& D_in) {
  TORCH_CHECK(u_in.dim() == 3 && delta_in.sizes() == u_in.sizes(), "selective_scan: u and delta must be (Bt, L, E)");
  const int64_t nb = u_in.size(0), nl = u_in.size(1), ne = u_in.size(2);
  TORCH_CHECK(A_in.dim() == 2 && A_in.size(0) == ne, "selective_scan: A must be (E, S)");
  const int64_t ns = A_in.size(1);
  TORCH_CHECK(ns >= 1 && ns <= 64, "selective_scan: the state size S must be in [1, 64], got ", ns);
  TORCH_CHECK(B_in.dim() == 3 && B_in.size(0) == nb && B_in.size(1) == nl && B_in.size(2) == ns &&
                  C_in.sizes() == B_in.sizes(),
              "selective_scan: B and C must be (Bt, L, S)");
  TORCH_CHECK(D_in.dim() == 1 && D_in.size(0) == ne, "selective_scan: D must be (E,)");
  auto f32 = [](const at::Tensor& t) { return t.to(at::kFloat).contiguous(); };
  // Channel-major (Bt, E, L): each sequence is contiguous, as in descpp's numba kernel.
  auto by_channel = [](const at::Tensor& t) { return t.to(at::kFloat).transpose(1, 2).contiguous(); };
  const at::Tensor u = by_channel(u_in), delta = by_channel(delta_in);
  const at::Tensor A = f32(A_in), B = f32(B_in), C = f32(C_in), D = f32(D_in);
  at::Tensor y = at::empty({nb, ne, nl}, u.options());
  const float *pu = u.data_ptr<float>(), *pdt = delta.data_ptr<float>(), *pA = A.data_ptr<float>();
  const float *pB = B.data_ptr<float>(), *pC = C.data_ptr<float>(), *pD = D.data_ptr<float>();
  float* py = y.data_ptr<float>();
  at::parallel_for(0, nb * ne, 16, [&](int64_t begin, int64_t end) {
    for (int64_t item = begin; item < end; ++item) {
      const int64_t b = item / ne, e = item % ne;
      const int64_t seq = item * nl;
      const float* bb = pB + b * nl * ns;
      const float* cb = pC + b * nl * ns;
      if (ns == 16) {
        ScanSequence<16>(pu + seq, pdt + seq, pA + e * ns, bb, cb, pD[e], nl, ns, py + seq);
      } else {
        ScanSequence<0>(pu + seq, pdt + seq, pA + e * ns, bb, cb, pD[e], nl, ns, py + seq);
      }
    }
  });
  return y.transpose(1, 2).contiguous();
}

}  // namespace

TORCH_LIBRARY(descpp, m) {
  m.def("selective_scan(Tensor u, Tensor delta, Tensor A, Tensor B, Tensor C, Tensor D) -> Tensor");
}

TORCH_LIBRARY_IMPL(descpp, CPU, m) { m.impl("selective_scan", &SelectiveScanCpu); }
