// The layer norm kernels in f32 on every ISA this CPU has (the AVX-512 rows and column pass, the portable
// loops) against the same kernels in f64, forward and backward. The op tests gradcheck only f64, so this
// is where the f32 SIMD backward is checked.
#include <doctest/doctest.h>

#include <cmath>
#include <string>
#include <vector>

#include "kernels/cpu/cpu_features.h"
#include "kernels/cpu/layer_norm.h"
#include "tensor/tensor.h"
#include "tensor/view.h"

using namespace vigt;
using namespace vigt::cpu;

namespace {

Tensor filled(const Shape& shape, double phase, DType dtype) {
  Tensor t = empty(shape, DType::f64);
  double* p = t.data<double>();
  for (int64_t i = 0; i < t.numel(); ++i) p[i] = double(float(std::sin(phase + 0.731 * double(i)) * 2.0 + 0.3));  // f32-exact
  return dtype == DType::f64 ? t : cast(t, dtype);
}

// |a - b| <= atol + rtol |b| everywhere; returns the number of elements off.
int64_t count_off(const Tensor& a32, const Tensor& b64, double rtol, double atol) {
  const Tensor a = cast(a32, DType::f64);
  int64_t bad = 0;
  for (int64_t i = 0; i < a.numel(); ++i) {
    const double x = a.data<double>()[i], y = b64.data<double>()[i];
    bad += !(std::abs(x - y) <= atol + rtol * std::abs(y));
  }
  return bad;
}

}  // namespace

TEST_CASE("layer_norm kernels: f32 on every ISA against f64, forward and backward") {
  for (int64_t c : {384, 203}) {  // a multiple of 16 and one with a masked tail (and a partial 64-column block)
    const int64_t rows = 37;
    const Shape shape{rows, c};
    const Tensor x64 = filled(shape, 0.1, DType::f64), g64 = filled(shape, 1.7, DType::f64);
    const Tensor w64 = filled({c}, 2.9, DType::f64), b64 = filled({c}, 4.1, DType::f64);
    Tensor y64 = empty(shape, DType::f64), m64 = empty({rows}, DType::f64), r64 = empty({rows}, DType::f64);
    Tensor gx64 = empty(shape, DType::f64), gw64 = empty({c}, DType::f64), gb64 = empty({c}, DType::f64);
    layer_norm_forward(x64, w64, b64, 1e-6, y64, m64, r64);
    layer_norm_backward(g64, x64, w64, m64, r64, gx64, gw64, gb64);
    for (Isa isa : {Isa::scalar, Isa::avx2, Isa::avx512}) {
      if (int(isa) > int(detected_isa())) continue;
      CAPTURE(isa_name(isa));
      CAPTURE(c);
      IsaGuard guard(isa);
      const Tensor x = cast(x64, DType::f32), g = cast(g64, DType::f32), w = cast(w64, DType::f32), b = cast(b64, DType::f32);
      Tensor y = empty(shape), m = empty({rows}), r = empty({rows}), gx = empty(shape), gw = empty({c}), gb = empty({c});
      layer_norm_forward(x, w, b, 1e-6, y, m, r);
      layer_norm_backward(g, x, w, m, r, gx, gw, gb);
      // Values are O(1) (|x|, |g|, |w| <= 2.3, unit-variance rows): the f32 formulas round a few times at
      // 6e-8 each, and the row/column sums are in double, so 1e-5 relative + 1e-5 absolute holds with
      // room; a wrong lane, mask or stride is off by O(1).
      CHECK(count_off(y, y64, 1e-5, 1e-5) == 0);
      CHECK(count_off(r, r64, 1e-5, 1e-5) == 0);
      CHECK(count_off(gx, gx64, 1e-5, 1e-5) == 0);
      CHECK(count_off(gw, gw64, 1e-5, 1e-5) == 0);
      CHECK(count_off(gb, gb64, 1e-5, 1e-5) == 0);
      // Without weight and bias: the other branches of the row code.
      Tensor y2 = empty(shape), gx2 = empty(shape);
      Tensor y2_64 = empty(shape, DType::f64), gx2_64 = empty(shape, DType::f64);
      layer_norm_forward(x64, Tensor(), Tensor(), 1e-6, y2_64, m64, r64);
      layer_norm_backward(g64, x64, Tensor(), m64, r64, gx2_64, Tensor(), Tensor());
      layer_norm_forward(x, Tensor(), Tensor(), 1e-6, y2, m, r);
      layer_norm_backward(g, x, Tensor(), m, r, gx2, Tensor(), Tensor());
      CHECK(count_off(y2, y2_64, 1e-5, 1e-5) == 0);
      CHECK(count_off(gx2, gx2_64, 1e-5, 1e-5) == 0);
    }
  }
}
