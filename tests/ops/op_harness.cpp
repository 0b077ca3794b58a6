#include "op_harness.h"

#include <cmath>
#include <functional>
#include <sstream>

#include "autograd/ops/ops.h"
#include "kernels/cuda/runtime.h"
#include "tensor/random.h"
#include "tensor/view.h"

namespace vigt::test {

namespace {

uint64_t seed_of(const OpCase& c) { return c.seed ? c.seed : std::hash<std::string>{}(c.name) | 1; }

// The same values in a strided layout: a transposed view (all dims reversed) of a buffer that also
// skips every other element of its last dim.
Tensor noncontiguous_copy(const Tensor& t) {
  const int64_t n = t.dim();
  Shape rev(t.shape().rbegin(), t.shape().rend());
  rev.push_back(2);
  Tensor buffer = zeros(rev, t.dtype(), t.device());
  Tensor strided = view::select(buffer, -1, 1);  // rev shape, strides doubled
  std::vector<int64_t> back(n);
  for (int64_t i = 0; i < n; ++i) back[i] = n - 1 - i;
  Tensor v = view::permute(strided, back);  // t's shape, reversed strides
  copy_into(v, t);
  return v;
}

double flat_value(const std::vector<double>& v, size_t i) { return v[i]; }

}  // namespace

std::vector<Tensor> make_inputs(const OpCase& c, DType dtype, bool with_grad) {
  Generator gen(seed_of(c));
  std::vector<Tensor> ins;
  for (const InputSpec& s : c.inputs) {
    Tensor t;
    if (s.fixed.defined()) {
      t = is_floating(s.fixed.dtype()) ? cast(s.fixed, dtype) : s.fixed;
    } else {
      // Draw in f64, round through f32, so the f32 run and the f64 reference see equal values.
      Tensor d = uniform(s.shape, s.lo, s.hi, DType::f64, gen);
      if (s.quantum > 0) {
        double* p = d.data<double>();
        for (int64_t i = 0; i < d.numel(); ++i) p[i] = std::round(p[i] / s.quantum) * s.quantum;
      }
      t = cast(cast(d, DType::f32), dtype);
    }
    if (with_grad && s.grad && !s.fixed.defined()) t.set_requires_grad(true);
    ins.push_back(t);
  }
  return ins;
}

std::string close_report(const Tensor& actual, const Tensor& expected, double rtol, double atol, const std::string& what) {
  if (actual.shape() != expected.shape()) return what + ": shape " + shape_str(actual.shape()) + ", expected " + shape_str(expected.shape());
  const auto a = to_vector(actual), e = to_vector(expected);
  size_t bad = 0, worst = 0;
  double worst_excess = -1;
  for (size_t i = 0; i < a.size(); ++i) {
    const double tol = atol + rtol * std::abs(e[i]);
    const double err = std::abs(a[i] - e[i]);
    const bool ok = err <= tol || (std::isnan(a[i]) && std::isnan(e[i])) || (std::isinf(e[i]) && a[i] == e[i]);
    if (!ok) {
      ++bad;
      if (!(err - tol <= worst_excess)) { worst_excess = err - tol; worst = i; }
    }
  }
  if (!bad) return "";
  std::ostringstream msg;
  msg << what << ": " << bad << " of " << a.size() << " elements off; worst at flat index " << worst << ": got " << flat_value(a, worst) << ", expected " << flat_value(e, worst) << " (rtol " << rtol << ", atol " << atol << ")";
  return msg.str();
}

void check_close(const Tensor& actual, const Tensor& expected, double rtol, double atol, const std::string& what) {
  REQUIRE_MESSAGE(actual.shape() == expected.shape(), what << ": shape " << shape_str(actual.shape()) << ", expected " << shape_str(expected.shape()));
  const std::string report = close_report(actual, expected, rtol, atol, what);
  CHECK_MESSAGE(report.empty(), report);
}

void check_forward(const OpCase& c) {
  std::vector<Tensor> in32 = make_inputs(c, DType::f32, false);
  std::vector<Tensor> in64 = make_inputs(c, DType::f64, false);
  Tensor y = c.op(in32);
  Tensor ref = c.reference(in64);
  REQUIRE_MESSAGE(y.dtype() == DType::f32, c.name << ": the f32 run returned " << dtype_name(y.dtype()));
  check_close(y, ref, c.rtol, c.atol, c.name + " forward (f32 vs f64 reference)");
  // The f64 run of the op itself must match the reference to near f64 precision.
  check_close(c.op(in64), ref, 1e-10, 1e-12, c.name + " forward (f64 vs f64 reference)");
}

void check_gradcheck(const OpCase& c) {
  std::vector<Tensor> ins = make_inputs(c, DType::f64, true);
  Tensor y = c.op(ins);
  Generator gen(seed_of(c) + 1);
  Tensor w = uniform(y.shape(), -1.0, 1.0, DType::f64, gen);  // L = sum(y * w)
  bool any = false;
  for (const Tensor& t : ins) any = any || t.requires_grad();
  REQUIRE_MESSAGE(any, c.name << ": gradcheck needs at least one input with grad=true");
  REQUIRE_MESSAGE(y.requires_grad(), c.name << ": the output does not require grad");
  backward(y, w);

  NoGradGuard no_grad;
  auto loss = [&]() {
    const auto yv = to_vector(c.op(ins));
    const auto wv = to_vector(w);
    double s = 0;
    for (size_t i = 0; i < yv.size(); ++i) s += yv[i] * wv[i];
    return s;
  };
  for (size_t k = 0; k < ins.size(); ++k) {
    const Tensor& x = ins[k];
    if (!x.requires_grad()) continue;
    Tensor analytic = x.grad();
    REQUIRE_MESSAGE(analytic.defined(), c.name << ": input " << k << " got no gradient");
    Tensor numeric = zeros(x.shape(), DType::f64);
    double* xp = x.data<double>();  // contiguous: made by make_inputs
    double* np = numeric.data<double>();
    for (int64_t i = 0; i < x.numel(); ++i) {
      const double orig = xp[i];
      xp[i] = orig + c.gc_eps;
      const double lp = loss();
      xp[i] = orig - c.gc_eps;
      const double lm = loss();
      xp[i] = orig;
      np[i] = (lp - lm) / (2 * c.gc_eps);
    }
    check_close(analytic, numeric, c.gc_rtol, c.gc_atol, c.name + " gradient of input " + std::to_string(k));
  }
}

void check_noncontiguous(const OpCase& c) {
  // f64 so that only layout bugs (errors of order 1) can fail, not the rounding of a different
  // but valid summation order (<= 1e-12 relative at these sizes).
  std::vector<Tensor> dense = make_inputs(c, DType::f64, true);
  std::vector<Tensor> strided;
  for (size_t k = 0; k < dense.size(); ++k) {
    if (c.inputs[k].fixed.defined() && !is_floating(dense[k].dtype())) {
      strided.push_back(dense[k].dim() ? noncontiguous_copy(dense[k]) : dense[k]);
      continue;
    }
    Tensor s = dense[k].dim() ? noncontiguous_copy(dense[k].detach()) : clone(dense[k].detach());
    if (dense[k].requires_grad()) s.set_requires_grad(true);
    strided.push_back(s);
  }
  Tensor y_dense = c.op(dense);
  Tensor y_strided = c.op(strided);
  check_close(y_strided, y_dense, 1e-10, 1e-12, c.name + " forward on strided inputs");
  if (!c.gradcheck || !y_dense.requires_grad()) return;
  Generator gen(seed_of(c) + 2);
  Tensor w = uniform(y_dense.shape(), -1.0, 1.0, DType::f64, gen);
  backward(y_dense, w);
  backward(y_strided, noncontiguous_copy(w));  // a strided incoming gradient too
  for (size_t k = 0; k < dense.size(); ++k) {
    if (!dense[k].requires_grad()) continue;
    check_close(strided[k].grad(), dense[k].grad(), 1e-10, 1e-12, c.name + " gradient of input " + std::to_string(k) + " on strided inputs");
  }
}

// Tolerances of the GPU-vs-CPU comparison.
//  - Forward, f32: the case's own (rtol, atol) bound the distance of a correct f32 computation from
//    the exact value (check_forward enforces it on the CPU); a correct GPU run is also within it,
//    but rounds differently (another summation order, CUDA's libm - within 1-2 ulp like glibc's -,
//    FMA contraction), so by the triangle inequality the two runs are within twice the bound.
//  - Forward, f64: the same argument on check_forward's f64 bound (1e-10, 1e-12).
//  - Gradients, f64: the same f64 formulas in another summation order (tree reductions instead of
//    serial loops): error <= n eps sum|terms| ~ 1e4 * 1.1e-16 * 1e2 = 1e-10 at the largest case
//    sizes here; a wrong kernel is off by O(1), so 1e-9 relative + 1e-10 absolute still catches it.
constexpr double kF64Rtol = 2e-10, kF64Atol = 2e-12, kGradRtol = 1e-9, kGradAtol = 1e-10;

std::vector<std::string> cuda_parity_errors(const OpCase& c) {
  std::vector<std::string> errors;
  cuda::init();
  // f32 and f64 on contiguous device inputs, then f64 with every device input (and the incoming
  // gradient) a strided, transposed view, as check_noncontiguous does on the CPU.
  struct Mode {
    DType dtype;
    bool strided;
  };
  std::vector<Mode> modes = {{DType::f32, false}, {DType::f64, false}};
  if (c.noncontiguous) modes.push_back({DType::f64, true});
  for (const Mode& mode : modes) {
    const DType dtype = mode.dtype;
    const std::string tag = c.name + " [" + dtype_name(dtype) + (mode.strided ? ", strided cuda inputs" : "") + "]";
    const bool grads = dtype == DType::f64 && c.gradcheck;
    try {
      std::vector<Tensor> host = make_inputs(c, dtype, grads);
      std::vector<Tensor> dev;
      for (const Tensor& t : host) {
        Tensor d = to_device(t.detach(), Device::cuda);
        if (mode.strided && d.dim() > 0) d = noncontiguous_copy(d);
        if (t.requires_grad()) d.set_requires_grad(true);
        dev.push_back(d);
      }
      Tensor y_host = c.op(host);
      Tensor y_dev = c.op(dev);
      if (y_dev.device() != Device::cuda) {
        errors.push_back(tag + ": the op returned a " + device_name(y_dev.device()) + " tensor for cuda inputs");
        continue;
      }
      const double rtol = dtype == DType::f32 ? 2 * c.rtol : kF64Rtol, atol = dtype == DType::f32 ? 2 * c.atol : kF64Atol;
      std::string r = close_report(y_dev, y_host, rtol, atol, tag + " forward (cuda vs cpu)");
      if (!r.empty()) errors.push_back(r);
      if (!grads || !y_host.requires_grad()) continue;
      if (!y_dev.requires_grad()) {
        errors.push_back(tag + ": the cuda output does not require grad");
        continue;
      }
      Generator gen(seed_of(c) + 3);
      const Tensor w = uniform(y_host.shape(), -1.0, 1.0, DType::f64, gen);
      backward(y_host, w);
      const Tensor w_dev = to_device(w, Device::cuda);
      backward(y_dev, mode.strided ? noncontiguous_copy(w_dev) : w_dev);
      for (size_t k = 0; k < host.size(); ++k) {
        if (!host[k].requires_grad()) continue;
        const Tensor gh = host[k].grad(), gd = dev[k].grad();
        if (!gd.defined() || gd.device() != Device::cuda) {
          errors.push_back(tag + ": input " + std::to_string(k) + " got no cuda gradient");
          continue;
        }
        r = close_report(gd, gh, kGradRtol, kGradAtol, tag + " gradient of input " + std::to_string(k) + " (cuda vs cpu)");
        if (!r.empty()) errors.push_back(r);
      }
      cuda::synchronize();  // an asynchronous kernel fault surfaces here, named, instead of in a later case
    } catch (const std::exception& e) {
      errors.push_back(tag + ": " + e.what());
    }
  }
  return errors;
}

bool check_cuda_parity(const OpCase& c) {
  if (!cuda::available()) {
    MESSAGE("skipped CUDA parity: no CUDA device on this machine, or a build without CUDA");
    return false;
  }
  const std::vector<std::string> errors = cuda_parity_errors(c);
  for (const std::string& e : errors) FAIL_CHECK(e);
  CHECK_MESSAGE(errors.empty(), c.name << ": " << errors.size() << " CUDA parity failures");  // one assertion per case: the counts show what ran
  return true;
}

}  // namespace vigt::test
