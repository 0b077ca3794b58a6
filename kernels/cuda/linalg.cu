// bmm for strided views: see linalg.h. The f32 path maps each view onto the GEMM's row-major
// operand (element (i, j) at i * ld + j, or j * ld + i for a matrix stored transposed), exactly as
// autograd/ops/linalg.cpp does for the CPU GEMM, so transposed views (k^T, w^T) cost no copy.
#include "kernels/cuda/gemm.h"
#include "kernels/cuda/launch.cuh"
#include "kernels/cuda/linalg.h"

namespace vigt::cuda {

namespace {

constexpr int kTile = 16;

struct MatLayout {
  bool ok = false;
  bool trans = false;
  int64_t ld = 0;
};

MatLayout layout_of(int64_t r, int64_t c, int64_t rs, int64_t cs) {
  if (cs == 1 || c == 1) {
    const int64_t ld = r == 1 ? std::max<int64_t>(c, 1) : rs;
    if (ld >= std::max<int64_t>(c, 1)) return {true, false, ld};
  }
  if (rs == 1 || r == 1) {
    const int64_t ld = c == 1 ? std::max<int64_t>(r, 1) : cs;
    if (ld >= std::max<int64_t>(r, 1)) return {true, true, ld};
  }
  return {};
}

MatLayout layout_of(const Tensor& t) {
  const int64_t n = t.dim();
  return layout_of(t.shape()[n - 2], t.shape()[n - 1], t.strides()[n - 2], t.strides()[n - 1]);
}

// C tile (blockIdx.y, blockIdx.x) of batch entry z: 16 x 16 outputs, one per thread; A and B tiles
// staged in shared memory, each element read through its own strides (any layout). K is summed in
// index order, one FMA per step.
template <typename T>
__global__ void strided_gemm_kernel(detail::StridedIndexer<3> batch, int64_t nbatch, int64_t m, int64_t n, int64_t k, const T* a, int64_t ars,
                                    int64_t acs, const T* b, int64_t brs, int64_t bcs, T* c, int64_t ldc, T beta) {
  __shared__ T as[kTile][kTile + 1];
  __shared__ T bs[kTile][kTile + 1];
  const int64_t i = int64_t(blockIdx.y) * kTile + threadIdx.y, j = int64_t(blockIdx.x) * kTile + threadIdx.x;
  for (int64_t z = blockIdx.z; z < nbatch; z += gridDim.z) {
    int64_t off[3];
    batch.offsets(z, off);
    const T* ap = a + off[0];
    const T* bp = b + off[1];
    T* cp = c + off[2];
    T acc = 0;
    for (int64_t k0 = 0; k0 < k; k0 += kTile) {
      const int64_t ka = k0 + threadIdx.x, kb = k0 + threadIdx.y;
      as[threadIdx.y][threadIdx.x] = (i < m && ka < k) ? ap[i * ars + ka * acs] : T(0);
      bs[threadIdx.y][threadIdx.x] = (kb < k && j < n) ? bp[kb * brs + j * bcs] : T(0);
      __syncthreads();
      const int64_t steps = k - k0 < kTile ? k - k0 : int64_t(kTile);
      for (int64_t q = 0; q < steps; ++q) acc = fma(as[threadIdx.y][q], bs[q][threadIdx.x], acc);
      __syncthreads();
    }
    if (i < m && j < n) cp[i * ldc + j] = beta != T(0) ? acc + beta * cp[i * ldc + j] : acc;
  }
}

template <typename T>
void strided_gemm(const Tensor& a, const Tensor& b, const Tensor& c, double beta, const Shape& batch_shape) {
  const int64_t nd = a.dim();
  const int64_t m = a.shape()[nd - 2], k = a.shape()[nd - 1], n = b.shape()[nd - 1];
  const Shape sa(a.strides().begin(), a.strides().end() - 2), sb(b.strides().begin(), b.strides().end() - 2), sc(c.strides().begin(), c.strides().end() - 2);
  const auto ix = detail::make_indexer<3>(batch_shape, {&sa, &sb, &sc}, "matmul");
  const int64_t nbatch = shape_numel(batch_shape);
  const dim3 grid(unsigned((n + kTile - 1) / kTile), unsigned((m + kTile - 1) / kTile), unsigned(std::min<int64_t>(nbatch, 65535)));
  if (grid.y > 65535) throw std::invalid_argument("kernels/cuda/linalg.cu: matmul with m = " + std::to_string(m) + " rows is too tall for the f64 kernel's grid");
  strided_gemm_kernel<T><<<grid, dim3(kTile, kTile)>>>(ix, nbatch, m, n, k, a.data<T>(), a.strides()[nd - 2], a.strides()[nd - 1], b.data<T>(),
                                                       b.strides()[nd - 2], b.strides()[nd - 1], c.data<T>(), n, T(beta));
  detail::check_launch("strided_gemm_kernel");
}

// f32 and bf16 through the GEMM: batch dims merged where the strides allow, the innermost merged run
// one batched call (the CPU's bmm_typed plan). a and b share a dtype; c is f32, or bf16 for bf16 a.
void gemm_f32_bf16(Tensor a, Tensor b, const Tensor& c, double beta, const Shape& batch, const Tensor& bias) {
  const int64_t nd = a.dim();
  const int64_t m = a.shape()[nd - 2], k = a.shape()[nd - 1], n = b.shape()[nd - 1];
  MatLayout la = layout_of(a), lb = layout_of(b);
  if (!la.ok) { a = contiguous_copy(a); la = layout_of(a); }
  if (!lb.ok) { b = contiguous_copy(b); lb = layout_of(b); }
  const Shape sa(a.strides().begin(), a.strides().end() - 2), sb(b.strides().begin(), b.strides().end() - 2), sc(c.strides().begin(), c.strides().end() - 2);
  const auto ix = detail::make_indexer<3>(batch, {&sa, &sb, &sc}, "matmul");
  const int pd = ix.nd;
  const int64_t inner = ix.shape[pd - 1];
  const int64_t outer = std::max<int64_t>(shape_numel(batch), 1) / std::max<int64_t>(inner, 1);
  GemmParams p;
  p.m = m;
  p.n = n;
  p.k = k;
  p.lda = la.ld;
  p.trans_a = la.trans;
  p.ldb = lb.ld;
  p.trans_b = lb.trans;
  p.ldc = std::max<int64_t>(n, 1);
  p.beta = float(beta);
  p.a_type = p.b_type = a.dtype();
  p.c_type = c.dtype();
  p.allow_tf32 = allow_tf32();  // off by default: exact f32, CPU parity (runtime.h)
  if (bias.defined()) {
    p.epilogue = GemmEpilogue::bias;
    p.bias = bias.raw_data();
    p.bias_type = bias.dtype();
  }
  p.batch = inner;
  p.stride_a = ix.strides[0][pd - 1];
  p.stride_b = ix.strides[1][pd - 1];
  p.stride_c = ix.strides[2][pd - 1];
  const char* ap = static_cast<const char*>(a.raw_data());
  const char* bp = static_cast<const char*>(b.raw_data());
  char* cp = static_cast<char*>(c.raw_data());
  const int64_t ea = int64_t(a.element_size()), ec = int64_t(c.element_size());
  int64_t idx[detail::kMaxDims] = {};
  for (int64_t o = 0; o < outer; ++o) {
    int64_t off[3] = {0, 0, 0};
    for (int d = 0; d < pd - 1; ++d)
      for (int q = 0; q < 3; ++q) off[q] += idx[d] * ix.strides[q][d];
    p.a = ap + off[0] * ea;
    p.b = bp + off[1] * ea;
    p.c = cp + off[2] * ec;
    gemm(p, GemmVariant::best);
    for (int d = pd - 2; d >= 0; --d) {
      if (++idx[d] < ix.shape[d]) break;
      idx[d] = 0;
    }
  }
}

}  // namespace

void bmm(const Tensor& a, const Tensor& b, const Tensor& c, double beta, const Tensor& bias_in) {
  detail::require_cuda("matmul", {&a, &b, &c, &bias_in});
  if (a.dim() < 2 || b.dim() != a.dim() || c.dim() != a.dim())
    throw std::invalid_argument("kernels/cuda/linalg.cu: bmm needs [batch..., m, k] x [batch..., k, n] of one rank, got " + shape_str(a.shape()) + " x " +
                                shape_str(b.shape()));
  if (!c.is_contiguous()) throw std::invalid_argument("kernels/cuda/linalg.cu: bmm output must be contiguous");
  if (c.numel() == 0) return;
  const Shape batch(a.shape().begin(), a.shape().end() - 2);
  if (b.dtype() != a.dtype()) throw std::invalid_argument(std::string("kernels/cuda/linalg.cu: matmul: operand dtypes differ: ") + dtype_name(a.dtype()) + " and " + dtype_name(b.dtype()));
  const bool c_ok = c.dtype() == a.dtype() || (a.dtype() == DType::bf16 && c.dtype() == DType::f32);
  if (!c_ok) throw std::invalid_argument(std::string("kernels/cuda/linalg.cu: matmul: a ") + dtype_name(a.dtype()) + " product cannot write a " + dtype_name(c.dtype()) + " result");
  Tensor bias;
  if (bias_in.defined()) {
    if (a.dtype() == DType::f64) throw std::invalid_argument("kernels/cuda/linalg.cu: the f64 matmul has no bias epilogue");
    if (bias_in.dim() != 1 || bias_in.size(0) != c.shape().back() || bias_in.dtype() != c.dtype())
      throw std::invalid_argument("kernels/cuda/linalg.cu: matmul bias " + shape_str(bias_in.shape()) + " " + dtype_name(bias_in.dtype()) + " for a " +
                                  shape_str(c.shape()) + " " + dtype_name(c.dtype()) + " result");
    bias = bias_in.is_contiguous() ? bias_in : contiguous_copy(bias_in);
  }
  if (a.dtype() == DType::f32 || a.dtype() == DType::bf16) return gemm_f32_bf16(a, b, c, beta, batch, bias);
  if (a.dtype() == DType::f64) return strided_gemm<double>(a, b, c, beta, batch);
  throw std::invalid_argument(std::string("kernels/cuda/linalg.cu: matmul: expected f32, bf16 or f64, got ") + dtype_name(a.dtype()));
}

}  // namespace vigt::cuda
