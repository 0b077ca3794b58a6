#include "vigt/eval/model_field.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <stdexcept>

#include "autograd/grad_mode.h"
#include "autograd/ops/ops.h"
#include "kernels/cpu/gemm.h"

namespace vigt::eval {

LogitField model_field(const model::ViGT& model, const Tensor& bev) {
  if (bev.dim() != 4 || bev.size(0) != 1) throw std::invalid_argument("model_field: bev must be [1, F, H, W], got " + shape_str(bev.shape()));
  return [&model, bev](const float* points, int64_t n, float* logits) {
    if (n == 0) return;
    NoGradGuard no_grad;
    const Tensor q = on_device(from_buffer(points, {1, n, 3}), bev.device());
    const Tensor l = on_device(contiguous(model.decode(bev, q)), Device::cpu);  // [1, n]
    std::memcpy(logits, l.data<float>(), size_t(n) * sizeof(float));
  };
}

namespace {

std::vector<float> floats(const Tensor& t) {
  Tensor c = contiguous_copy(cast(on_device(t.detach(), Device::cpu), DType::f32));
  return std::vector<float>(c.data<float>(), c.data<float>() + c.numel());
}

constexpr int64_t kBlock = 256;

// out[n, D] = x[n, D] W^T + b (+ out when accumulate), W [D, D] row-major.
void dense(const float* x, const float* w, const float* b, float* out, int64_t n, int64_t d, bool accumulate) {
  cpu::sgemm(cpu::Trans::no, cpu::Trans::yes, n, d, d, 1.0f, x, d, w, d, accumulate ? 1.0f : 0.0f, out, d);
  for (int64_t i = 0; i < n; ++i)
    for (int64_t c = 0; c < d; ++c) out[i * d + c] += b[c];
}

// Bilinear read of a per-cell table [H*W, C] at normalised (x_n -> rows, y_n -> cols) exactly as
// grid_sample(align_corners=False, padding=border): row = clip(x_n H - 1/2, 0, H-1), likewise col.
inline void bilinear(const float* table, int64_t H, int64_t W, int64_t C, float xn, float yn, float* out) {
  float fr = std::clamp(xn * float(H) - 0.5f, 0.0f, float(H - 1));
  float fc = std::clamp(yn * float(W) - 0.5f, 0.0f, float(W - 1));
  if (std::isnan(fr)) fr = 0;
  if (std::isnan(fc)) fc = 0;
  const int64_t r0 = int64_t(std::floor(fr)), c0 = int64_t(std::floor(fc));
  const int64_t r1 = std::min(r0 + 1, H - 1), c1 = std::min(c0 + 1, W - 1);
  const float ar = fr - float(r0), ac = fc - float(c0);
  const float w00 = (1 - ar) * (1 - ac), w01 = (1 - ar) * ac, w10 = ar * (1 - ac), w11 = ar * ac;
  const float* t00 = table + (r0 * W + c0) * C;
  const float* t01 = table + (r0 * W + c1) * C;
  const float* t10 = table + (r1 * W + c0) * C;
  const float* t11 = table + (r1 * W + c1) * C;
  for (int64_t c = 0; c < C; ++c) out[c] = w00 * t00[c] + w01 * t01[c] + w10 * t10[c] + w11 * t11[c];
}

}  // namespace

FoldedDecoder::FoldedDecoder(const model::ImplicitDecoder& dec, const Tensor& bev_in) {
  Tensor bev = bev_in.dim() == 4 ? select(bev_in, 0, 0) : bev_in;
  if (bev.dim() != 3) throw std::invalid_argument("FoldedDecoder: bev must be [F, H, W] or [1, F, H, W], got " + shape_str(bev_in.shape()));
  F_ = bev.size(0), H_ = bev.size(1), W_ = bev.size(2);
  D_ = dec.zq_projection->weight.size(0);
  blocks_ = int64_t(dec.feature_projections.size());
  if (dec.zq_projection->weight.size(1) != F_) throw std::invalid_argument("FoldedDecoder: BEV channels do not match the decoder");
  for (int a = 0; a < 3; ++a) {
    // The model's float32 ROI constants and their float32 difference (normalize_queries).
    lo_[a] = float(dec.roi_min[size_t(a)]);
    range_[a] = float(dec.roi_max[size_t(a)]) - lo_[a];
  }
  const int64_t HW = H_ * W_, K = blocks_, D = D_;
  const std::vector<float> feat = floats(bev);  // [F, HW]
  // Stacked maps [(1+K) D, F] and [K D, F] applied to every cell's feature vector.
  std::vector<float> b1(size_t((1 + K) * D * F_)), b2(size_t(K * D * F_)), bias1(size_t((1 + K) * D), 0.0f);
  const std::vector<float> wz = floats(dec.zq_projection->weight);  // [D, F]
  std::copy(wz.begin(), wz.end(), b1.begin());
  for (int64_t k = 0; k < K; ++k) {
    const std::vector<float> g = floats(dec.feature_projections[size_t(k)]->weight);  // [D, 2F]
    const std::vector<float> gb = floats(dec.feature_projections[size_t(k)]->bias);   // [D]
    for (int64_t o = 0; o < D; ++o) {
      std::copy(g.begin() + o * 2 * F_, g.begin() + o * 2 * F_ + F_, b1.begin() + ((1 + k) * D + o) * F_);
      std::copy(g.begin() + o * 2 * F_ + F_, g.begin() + (o + 1) * 2 * F_, b2.begin() + (k * D + o) * F_);
      bias1[size_t((1 + k) * D + o)] = gb[size_t(o)];
    }
  }
  m1_.assign(size_t(HW * (1 + K) * D), 0.0f);
  m2_.assign(size_t(HW * K * D), 0.0f);
  // m1[HW, (1+K)D] = feat^T [HW, F] * b1^T [F, (1+K)D]
  cpu::sgemm(cpu::Trans::yes, cpu::Trans::yes, HW, (1 + K) * D, F_, 1.0f, feat.data(), HW, b1.data(), F_, 0.0f, m1_.data(), (1 + K) * D);
  cpu::sgemm(cpu::Trans::yes, cpu::Trans::yes, HW, K * D, F_, 1.0f, feat.data(), HW, b2.data(), F_, 0.0f, m2_.data(), K * D);
  for (int64_t c = 0; c < HW; ++c)
    for (int64_t j = 0; j < (1 + K) * D; ++j) m1_[size_t(c * (1 + K) * D + j)] += bias1[size_t(j)];
  aq_ = floats(dec.q_projection->weight);  // [D, 3]
  dq_w1_ = floats(dec.dq_block->fc1->weight), dq_b1_ = floats(dec.dq_block->fc1->bias);
  dq_w2_ = floats(dec.dq_block->fc2->weight), dq_b2_ = floats(dec.dq_block->fc2->bias);
  off_ = floats(dec.dq_head->weight);  // [2, D]
  p_w_ = floats(dec.query_projection->weight), p_b_ = floats(dec.query_projection->bias);  // [D, 3], [D]
  for (int64_t k = 0; k < K; ++k) {
    const auto& r = dec.residuals[size_t(k)];
    for (auto [dst, src] : {std::pair{&res_w1_, &r->fc1->weight}, std::pair{&res_b1_, &r->fc1->bias},
                            std::pair{&res_w2_, &r->fc2->weight}, std::pair{&res_b2_, &r->fc2->bias}}) {
      const std::vector<float> v = floats(*src);
      dst->insert(dst->end(), v.begin(), v.end());
    }
  }
  o_w_ = floats(dec.occupancy->weight);  // [1, D]
  o_b_ = floats(dec.occupancy->bias)[0];
}

void FoldedDecoder::operator()(const float* points, int64_t n, float* logits) const {
  const int64_t nb = (n + kBlock - 1) / kBlock;
  const int64_t K = blocks_, D = D_;
  const size_t scratch_size = size_t(kBlock * (3 + 2 + (1 + K) * D + K * D + 4 * D));
#pragma omp parallel
  {
    // One scratch buffer per thread, grown once and kept: no allocation per call after the first.
    thread_local std::vector<float> scratch;
    if (scratch.size() < scratch_size) scratch.resize(scratch_size);
#pragma omp for schedule(static)
    for (int64_t b = 0; b < nb; ++b) {
      const int64_t s = b * kBlock;
      block(points + 3 * s, std::min(kBlock, n - s), logits + s, scratch.data());
    }
  }
}

void FoldedDecoder::block(const float* pts, int64_t n, float* logits, float* scratch) const {
  const int64_t K = blocks_, D = D_, C1 = (1 + K) * D, C2 = K * D;
  float* qn = scratch;                 // [n, 3]
  float* rxy = qn + 3 * kBlock;        // [n, 2]
  float* s1 = rxy + 2 * kBlock;        // [n, C1]
  float* s2 = s1 + C1 * kBlock;        // [n, C2]
  float* h = s2 + C2 * kBlock;         // [n, D]
  float* r = h + D * kBlock;           // [n, D]
  float* t = r + D * kBlock;           // [n, D]
  float* net = t + D * kBlock;         // [n, D]
  for (int64_t i = 0; i < n; ++i)
    for (int a = 0; a < 3; ++a) qn[3 * i + a] = std::clamp((pts[3 * i + a] - lo_[a]) / range_[a], 0.0f, 1.0f);
  for (int64_t i = 0; i < n; ++i) bilinear(m1_.data(), H_, W_, C1, qn[3 * i], qn[3 * i + 1], s1 + i * C1);
  // h = Aq qn + Z(zq)
  for (int64_t i = 0; i < n; ++i)
    for (int64_t o = 0; o < D; ++o)
      h[i * D + o] = aq_[size_t(3 * o)] * qn[3 * i] + aq_[size_t(3 * o + 1)] * qn[3 * i + 1] + aq_[size_t(3 * o + 2)] * qn[3 * i + 2] + s1[i * C1 + o];
  // ResidualFullyConnected: y = relu(x) + fc2(relu(fc1(relu(x))))
  auto resfc = [&](float* x, const float* w1, const float* b1, const float* w2, const float* b2) {
    for (int64_t j = 0; j < n * D; ++j) r[j] = std::max(x[j], 0.0f);
    dense(r, w1, b1, t, n, D, false);
    for (int64_t j = 0; j < n * D; ++j) t[j] = std::max(t[j], 0.0f);
    std::memcpy(x, r, size_t(n * D) * sizeof(float));
    dense(t, w2, b2, x, n, D, true);
  };
  resfc(h, dq_w1_.data(), dq_b1_.data(), dq_w2_.data(), dq_b2_.data());
  for (int64_t i = 0; i < n; ++i) {
    float d0 = 0, d1 = 0;
    for (int64_t c = 0; c < D; ++c) { d0 += off_[size_t(c)] * h[i * D + c]; d1 += off_[size_t(D + c)] * h[i * D + c]; }
    rxy[2 * i] = qn[3 * i] + d0;       // not clamped: border padding clamps the sampling coordinate
    rxy[2 * i + 1] = qn[3 * i + 1] + d1;
  }
  for (int64_t i = 0; i < n; ++i) bilinear(m2_.data(), H_, W_, C2, rxy[2 * i], rxy[2 * i + 1], s2 + i * C2);
  for (int64_t i = 0; i < n; ++i)
    for (int64_t o = 0; o < D; ++o)
      net[i * D + o] = p_w_[size_t(3 * o)] * qn[3 * i] + p_w_[size_t(3 * o + 1)] * qn[3 * i + 1] + p_w_[size_t(3 * o + 2)] * qn[3 * i + 2] + p_b_[size_t(o)];
  for (int64_t k = 0; k < K; ++k) {
    for (int64_t i = 0; i < n; ++i)
      for (int64_t o = 0; o < D; ++o) net[i * D + o] += s1[i * C1 + (1 + k) * D + o] + s2[i * C2 + k * D + o];
    resfc(net, res_w1_.data() + k * D * D, res_b1_.data() + k * D, res_w2_.data() + k * D * D, res_b2_.data() + k * D);
  }
  for (int64_t i = 0; i < n; ++i) {
    float acc = o_b_;
    for (int64_t c = 0; c < D; ++c) acc += o_w_[size_t(c)] * std::max(net[i * D + c], 0.0f);
    logits[i] = acc;
  }
}

LogitField folded_field(std::shared_ptr<const FoldedDecoder> decoder) {
  return [decoder](const float* points, int64_t n, float* logits) { (*decoder)(points, n, logits); };
}

}  // namespace vigt::eval
