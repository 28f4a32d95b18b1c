// The Mamba branch's operators for LibTorch (forward only, float32, CPU), the same kernels as
// descpp's numba ones. TorchScript files exported with `--scan op` call them by name:
//  - descpp::mamba_conv_silu(xz, weight, bias): SiLU(causal depthwise conv) of xz's first E channels;
//  - descpp::mamba_scan_gated(u, x_dbl, dt_weight, dt_bias, A_t, D, xz): delta = softplus(dt_proj(dt)),
//    the selective scan, the D skip and the SiLU(z) gate in one pass (descpp/ops/fused.py has the shapes);
//  - descpp::selective_scan(u, delta, A, B, C, D): the scan alone (exports of models without them):
//      h_t = exp(delta_t * A) * h_{t-1} + delta_t * B_t * u_t,   y_t = <C_t, h_t> + D * u_t
//    u, delta (Bt, L, E); A (E, S); B, C (Bt, L, S); D (E,) -> y (Bt, L, E).
// Polynomial exp/log the compiler vectorises (-ffast-math); the fused kernels work in the network's
// own (Bt, L, E) layout, the scan over blocks of contiguous channels, the convolution over rows.
#include <ATen/Parallel.h>
#include <torch/library.h>
#include <torch/torch.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <type_traits>
#include <vector>

namespace {

constexpr float kLog2E = 1.4426950408889634f;

// 2^y for y <= 0: 2^n * p(y - n), n = trunc(y), p of degree 5 on (-1, 0] (descpp/ops/numba_math.py,
// the same coefficients); 2^-126 below -126.
inline float Exp2NonPositive(float y) {
  y = y < -126.0f ? -126.0f : y;
  // GCC 12 vectorises each form on some targets only: the conversion alone left the scan's state
  // loop scalar (8x slower) with -march=native and without -fopenmp; SSE2 has no vector trunc.
#ifdef __SSE4_1__
  const float whole = std::trunc(y);
  const int32_t n = static_cast<int32_t>(whole);
#else
  const int32_t n = static_cast<int32_t>(y);
  const float whole = static_cast<float>(n);
#endif
  const float f = y - whole;
  float p = 0.0009449035860598087f;
  p = p * f + 0.00920579768717289f;
  p = p * f + 0.0552973598241806f;
  p = p * f + 0.2401801496744156f;
  p = p * f + 0.6931437253952026f;
  p = p * f + 1.0f;
  const int32_t bits = (n + 127) << 23;
  float scale;
  std::memcpy(&scale, &bits, sizeof(scale));
  return p * scale;
}

// exp(x) for x <= 0 (delta > 0, A < 0).
inline float ExpNonPositive(float x) { return Exp2NonPositive(x * kLog2E); }

inline float SiLU(float x) {
  const float e = ExpNonPositive(-std::fabs(x));
  const float r = 1.0f / (1.0f + e);
  return x * (x >= 0.0f ? r : e * r);
}

// log(1 + exp(x)) = max(x, 0) + log1p(exp(-|x|)), log1p(v) = 2 atanh(v / (2 + v)) by its series.
inline float Softplus(float x) {
  const float v = ExpNonPositive(-std::fabs(x));
  const float r = v / (2.0f + v), r2 = r * r;
  float p = 1.0f / 13.0f;
  p = p * r2 + 1.0f / 11.0f;
  p = p * r2 + 1.0f / 9.0f;
  p = p * r2 + 1.0f / 7.0f;
  p = p * r2 + 1.0f / 5.0f;
  p = p * r2 + 1.0f / 3.0f;
  p = p * r2 + 1.0f;
  return (x > 0.0f ? x : 0.0f) + 2.0f * r * p;
}

constexpr int64_t kBlock = 128;  // channels per work item: its (S, kBlock) state stays in L1
constexpr int64_t kConvRows = 64;  // time steps per work item of the convolution
constexpr int64_t kPrefetchSteps = 2;  // the scan's rows are a page apart: no hardware prefetcher follows them
constexpr int64_t kLine = 16;  // float32 per 64-byte cache line

// Prefetch row[0, width): a hint per cache line and one for the last float (row need not start on a line).
inline void PrefetchRow(const float* row, int64_t width) {
  for (int64_t w = 0; w < width; w += kLine) __builtin_prefetch(row + w);
  __builtin_prefetch(row + width - 1);
}

at::Tensor Float32(const at::Tensor& t) { return t.to(at::kFloat).contiguous(); }

at::Tensor MambaConvSiluCpu(const at::Tensor& xz_in, const at::Tensor& weight_in, const at::Tensor& bias_in) {
  TORCH_CHECK(xz_in.dim() == 3, "mamba_conv_silu: xz must be (Bt, L, >= E)");
  TORCH_CHECK(weight_in.dim() == 2 && weight_in.size(1) <= xz_in.size(2),
              "mamba_conv_silu: weight must be (K, E) with E <= xz's channels");
  const int64_t nb = xz_in.size(0), nl = xz_in.size(1), nx = xz_in.size(2);
  const int64_t nk = weight_in.size(0), ne = weight_in.size(1);
  TORCH_CHECK(bias_in.dim() == 1 && bias_in.size(0) == ne, "mamba_conv_silu: bias must be (E,)");
  const at::Tensor xz = Float32(xz_in), weight = Float32(weight_in), bias = Float32(bias_in);
  at::Tensor out = at::empty({nb, nl, ne}, xz.options());
  const float *px = xz.data_ptr<float>(), *pw = weight.data_ptr<float>(), *pb = bias.data_ptr<float>();
  float* po = out.data_ptr<float>();
  // Whole rows, as the numba kernel: a row-major sweep streams xz.
  at::parallel_for(0, nb * nl, kConvRows, [&](int64_t begin, int64_t end) {
    for (int64_t row = begin; row < end; ++row) {
      const int64_t t = row % nl;
      float* o = po + row * ne;
#pragma omp simd
      for (int64_t e = 0; e < ne; ++e) o[e] = pb[e];
      for (int64_t j = std::max<int64_t>(0, nk - 1 - t); j < nk; ++j) {
        const float* x = px + (row - (nk - 1) + j) * nx;
        const float* wj = pw + j * ne;
#pragma omp simd
        for (int64_t e = 0; e < ne; ++e) o[e] += wj[e] * x[e];
      }
#pragma omp simd
      for (int64_t e = 0; e < ne; ++e) o[e] = SiLU(o[e]);
    }
  });
  return out;
}

at::Tensor MambaScanGatedCpu(const at::Tensor& u_in, const at::Tensor& x_dbl_in, const at::Tensor& dt_weight_in,
                             const at::Tensor& dt_bias_in, const at::Tensor& A_t_in, const at::Tensor& D_in,
                             const at::Tensor& xz_in) {
  TORCH_CHECK(u_in.dim() == 3, "mamba_scan_gated: u must be (Bt, L, E)");
  const int64_t nb = u_in.size(0), nl = u_in.size(1), ne = u_in.size(2);
  TORCH_CHECK(dt_weight_in.dim() == 2 && dt_weight_in.size(1) == ne, "mamba_scan_gated: dt_weight must be (R, E)");
  TORCH_CHECK(A_t_in.dim() == 2 && A_t_in.size(1) == ne, "mamba_scan_gated: A_t must be (S, E)");
  const int64_t nr = dt_weight_in.size(0), ns = A_t_in.size(0);
  TORCH_CHECK(x_dbl_in.dim() == 3 && x_dbl_in.size(0) == nb && x_dbl_in.size(1) == nl &&
                  x_dbl_in.size(2) == nr + 2 * ns,
              "mamba_scan_gated: x_dbl must be (Bt, L, R + 2S)");
  TORCH_CHECK(dt_bias_in.dim() == 1 && dt_bias_in.size(0) == ne && D_in.dim() == 1 && D_in.size(0) == ne,
              "mamba_scan_gated: dt_bias and D must be (E,)");
  TORCH_CHECK(xz_in.dim() == 3 && xz_in.size(0) == nb && xz_in.size(1) == nl && xz_in.size(2) == 2 * ne,
              "mamba_scan_gated: xz must be (Bt, L, 2E)");
  const at::Tensor u = Float32(u_in), x_dbl = Float32(x_dbl_in), dt_weight = Float32(dt_weight_in);
  const at::Tensor dt_bias = Float32(dt_bias_in), A_t = Float32(A_t_in), D = Float32(D_in), xz = Float32(xz_in);
  at::Tensor y = at::empty({nb, nl, ne}, u.options());
  const float *pu = u.data_ptr<float>(), *pxd = x_dbl.data_ptr<float>(), *pwd = dt_weight.data_ptr<float>();
  const float *pbd = dt_bias.data_ptr<float>(), *pa = A_t.data_ptr<float>(), *pd = D.data_ptr<float>();
  const float* pxz = xz.data_ptr<float>();
  float* py = y.data_ptr<float>();
  const int64_t nx = nr + 2 * ns, nblk = (ne + kBlock - 1) / kBlock;
  at::parallel_for(0, nb * nblk, 1, [&](int64_t begin, int64_t end) {
    std::vector<float> h(ns * kBlock), a2(ns * kBlock);
    float dt[kBlock], du[kBlock], acc[kBlock];
    // A full block's loops get a constant trip count (kWidth): without their remainder loops and
    // checks, as in descpp's numba scan (0.88-0.92x there).
    auto scan_block = [&](int64_t b, int64_t e0, auto kWidth, int64_t runtime_width) {
      const int64_t width = decltype(kWidth)::value > 0 ? decltype(kWidth)::value : runtime_width;
      std::fill(h.begin(), h.end(), 0.0f);
      for (int64_t s = 0; s < ns; ++s)  // the decays are 2^(delta * A log2(e))
        for (int64_t w = 0; w < width; ++w) a2[s * kBlock + w] = pa[s * ne + e0 + w] * kLog2E;
      for (int64_t t = 0; t < nl; ++t) {
        const int64_t row = b * nl + t;
        const float* xd = pxd + row * nx;
        const float* ut = pu + row * ne + e0;
        const int64_t ahead = b * nl + std::min(t + kPrefetchSteps, nl - 1);
        PrefetchRow(pu + ahead * ne + e0, width);
        PrefetchRow(pxz + ahead * 2 * ne + ne + e0, width);
#pragma omp simd
        for (int64_t w = 0; w < width; ++w) dt[w] = pbd[e0 + w];
        for (int64_t r = 0; r < nr; ++r) {
          const float dr = xd[r];
          const float* wr = pwd + r * ne + e0;
#pragma omp simd
          for (int64_t w = 0; w < width; ++w) dt[w] += dr * wr[w];
        }
#pragma omp simd
        for (int64_t w = 0; w < width; ++w) {
          const float d = Softplus(dt[w]);
          dt[w] = d;
          du[w] = d * ut[w];
          acc[w] = pd[e0 + w] * ut[w];
        }
        for (int64_t s = 0; s < ns; ++s) {
          const float bs = xd[nr + s], cs = xd[nr + ns + s];
          const float* as = a2.data() + s * kBlock;
          float* hs = h.data() + s * kBlock;
#pragma omp simd
          for (int64_t w = 0; w < width; ++w) {
            const float hv = Exp2NonPositive(dt[w] * as[w]) * hs[w] + du[w] * bs;
            hs[w] = hv;
            acc[w] += cs * hv;
          }
        }
        const float* z = pxz + row * 2 * ne + ne + e0;
        float* yt = py + row * ne + e0;
#pragma omp simd
        for (int64_t w = 0; w < width; ++w) yt[w] = acc[w] * SiLU(z[w]);
      }
    };
    for (int64_t item = begin; item < end; ++item) {
      const int64_t b = item / nblk, e0 = (item % nblk) * kBlock, width = std::min(kBlock, ne - e0);
      if (width == kBlock)
        scan_block(b, e0, std::integral_constant<int64_t, kBlock>(), width);
      else
        scan_block(b, e0, std::integral_constant<int64_t, 0>(), width);
    }
  });
  return y;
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
  m.def("mamba_conv_silu(Tensor xz, Tensor weight, Tensor bias) -> Tensor");
  m.def("mamba_scan_gated(Tensor u, Tensor x_dbl, Tensor dt_weight, Tensor dt_bias, Tensor A_t, Tensor D, "
        "Tensor xz) -> Tensor");
}

TORCH_LIBRARY_IMPL(descpp, CPU, m) {
  m.impl("selective_scan", &SelectiveScanCpu);
  m.impl("mamba_conv_silu", &MambaConvSiluCpu);
  m.impl("mamba_scan_gated", &MambaScanGatedCpu);
}
