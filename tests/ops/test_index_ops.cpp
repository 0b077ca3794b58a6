// Shape and index ops: concat, stack, split, index_select, gather, scatter_add.
#include <omp.h>

#include <cmath>
#include <string>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"
#include "tensor/random.h"
#include "tensor/view.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

InputSpec spec(Shape s) { return InputSpec{std::move(s), -1.0, 1.0, true, Tensor(), 0.0}; }
InputSpec index_spec(const std::vector<double>& values, Shape s) {
  return InputSpec{s, 0.0, 0.0, false, from_vector(values, s, DType::i64), 0.0};
}

// Copies and selections move values without arithmetic: exact.
OpCase exact(OpCase c) { c.rtol = c.atol = 0; return c; }

ref::Array ref_concat(const std::vector<ref::Array>& xs, int64_t dim) {
  Shape s = xs[0].shape;
  if (dim < 0) dim += int64_t(s.size());
  s[dim] = 0;
  for (const auto& x : xs) s[dim] += x.shape[dim];
  ref::Array out(s);
  for (int64_t f = 0; f < out.numel(); ++f) {
    auto idx = out.index(f);
    size_t k = 0;
    while (idx[dim] >= xs[k].shape[dim]) idx[dim] -= xs[k++].shape[dim];
    out.v[f] = xs[k].at(idx);
  }
  return out;
}

std::vector<ref::Array> arrays(const std::vector<Tensor>& in) {
  std::vector<ref::Array> a;
  for (const Tensor& t : in) a.push_back(ref::Array::of(t));
  return a;
}

std::vector<OpCase> concat_cases() {
  std::vector<OpCase> cases;
  struct Cfg { std::vector<Shape> shapes; int64_t dim; };
  for (const Cfg& cfg : {Cfg{{{2, 3}, {2, 1}, {2, 4}}, 1}, Cfg{{{1, 3}, {2, 3}}, 0}, Cfg{{{2, 2, 3}, {2, 2, 1}}, -1}, Cfg{{{2, 0, 3}, {2, 2, 3}}, 1}}) {
    OpCase c;
    c.name = "concat dim " + std::to_string(cfg.dim);
    for (const Shape& s : cfg.shapes) { c.inputs.push_back(spec(s)); c.name += " " + shape_str(s); }
    c.op = [cfg](const std::vector<Tensor>& in) { return concat(in, cfg.dim); };
    c.reference = [cfg](const std::vector<Tensor>& in) { return ref_concat(arrays(in), cfg.dim).tensor(); };
    cases.push_back(exact(c));
  }
  return cases;
}

std::vector<OpCase> stack_cases() {
  std::vector<OpCase> cases;
  for (int64_t dim : {0, 1, -1}) {
    OpCase c;
    c.name = "stack 3 x [2,3] dim " + std::to_string(dim);
    c.inputs = {spec({2, 3}), spec({2, 3}), spec({2, 3})};
    c.op = [dim](const std::vector<Tensor>& in) { return stack(in, dim); };
    c.reference = [dim](const std::vector<Tensor>& in) {
      // out[..., k, ...] = in[k][...]: concat of the inputs with a size-1 dim inserted.
      std::vector<ref::Array> xs = arrays(in);
      const int64_t d = dim < 0 ? dim + 3 : dim;
      for (auto& x : xs) x.shape.insert(x.shape.begin() + d, 1);
      return ref_concat(xs, d).tensor();
    };
    cases.push_back(exact(c));
  }
  return cases;
}

std::vector<OpCase> split_cases() {
  OpCase all;
  all.name = "split [5,4] sizes {2,0,3} dim 0, pieces re-joined in reverse";
  all.inputs = {spec({5, 4})};
  all.op = [](const std::vector<Tensor>& in) {
    auto p = split(in[0], {2, 0, 3}, 0);
    return concat({p[2], p[1], p[0]}, 0);
  };
  all.reference = [](const std::vector<Tensor>& in) {
    ref::Array x = ref::Array::of(in[0]), out(x.shape);
    for (int64_t i = 0; i < 5; ++i)
      for (int64_t j = 0; j < 4; ++j) out.at({i, j}) = x.at({i < 3 ? i + 2 : i - 3, j});
    return out.tensor();
  };
  OpCase one;  // the other pieces get no gradient: they must count as zeros
  one.name = "split [3,6] sizes {1,3,2} dim -1, middle piece only";
  one.inputs = {spec({3, 6})};
  one.op = [](const std::vector<Tensor>& in) { return split(in[0], {1, 3, 2}, -1)[1] * 1.0; };
  one.reference = [](const std::vector<Tensor>& in) {
    ref::Array x = ref::Array::of(in[0]), out({3, 3});
    for (int64_t i = 0; i < 3; ++i)
      for (int64_t j = 0; j < 3; ++j) out.at({i, j}) = x.at({i, j + 1});
    return out.tensor();
  };
  return {exact(all), exact(one)};
}

std::vector<OpCase> index_select_cases() {
  struct Cfg { Shape shape; int64_t dim; std::vector<double> idx; };
  std::vector<OpCase> cases;
  // Repeated indices make the backward a true scatter-add (sums of several gradients).
  for (const Cfg& cfg : {Cfg{{4, 3}, 0, {3, 0, 3, 1, 3}}, Cfg{{2, 3, 4}, 1, {2, 2, 0}}, Cfg{{2, 5}, -1, {4}}}) {
    OpCase c;
    c.name = "index_select " + shape_str(cfg.shape) + " dim " + std::to_string(cfg.dim) + " n " + std::to_string(cfg.idx.size());
    c.inputs = {spec(cfg.shape), index_spec(cfg.idx, {int64_t(cfg.idx.size())})};
    c.op = [cfg](const std::vector<Tensor>& in) { return index_select(in[0], cfg.dim, in[1]); };
    c.reference = [cfg](const std::vector<Tensor>& in) {
      ref::Array x = ref::Array::of(in[0]);
      const int64_t d = cfg.dim < 0 ? cfg.dim + x.dim() : cfg.dim;
      Shape s = x.shape;
      s[d] = int64_t(cfg.idx.size());
      ref::Array out(s);
      for (int64_t f = 0; f < out.numel(); ++f) {
        auto i = out.index(f);
        i[d] = int64_t(cfg.idx[i[d]]);
        out.v[f] = x.at(i);
      }
      return out.tensor();
    };
    cases.push_back(exact(c));
  }
  return cases;
}

// out[pos] = x[pos with pos[dim] replaced by idx[pos]]
ref::Array ref_gather(const ref::Array& x, int64_t dim, const ref::Array& idx) {
  ref::Array out(idx.shape);
  for (int64_t f = 0; f < out.numel(); ++f) {
    auto i = idx.index(f);
    i[dim] = int64_t(idx.v[f]);
    out.v[f] = x.at(i);
  }
  return out;
}

std::vector<OpCase> gather_cases() {
  struct Cfg { Shape x; int64_t dim; Shape idx_shape; std::vector<double> idx; };
  std::vector<OpCase> cases;
  for (const Cfg& cfg : {Cfg{{3, 4}, 1, {3, 2}, {0, 3, 2, 2, 1, 0}},
                         Cfg{{4, 3, 2}, 0, {5, 2, 1}, {3, 0, 1, 1, 3, 3, 2, 0, 0, 3}},  // idx smaller than x outside dim
                         Cfg{{2, 3}, -1, {2, 5}, {0, 0, 2, 1, 0, 2, 2, 2, 1, 0}}}) {
    OpCase c;
    c.name = "gather x " + shape_str(cfg.x) + " dim " + std::to_string(cfg.dim) + " idx " + shape_str(cfg.idx_shape);
    c.inputs = {spec(cfg.x), index_spec(cfg.idx, cfg.idx_shape)};
    c.op = [cfg](const std::vector<Tensor>& in) { return gather(in[0], cfg.dim, in[1]); };
    c.reference = [cfg](const std::vector<Tensor>& in) {
      const int64_t d = cfg.dim < 0 ? cfg.dim + int64_t(cfg.x.size()) : cfg.dim;
      return ref_gather(ref::Array::of(in[0]), d, ref::Array::of(in[1])).tensor();
    };
    cases.push_back(exact(c));
  }
  return cases;
}

std::vector<OpCase> scatter_add_cases() {
  struct Cfg { Shape x; int64_t dim; Shape idx_shape; std::vector<double> idx; Shape src; };
  std::vector<OpCase> cases;
  for (const Cfg& cfg : {Cfg{{3, 5}, 1, {3, 4}, {0, 4, 4, 1, 2, 2, 2, 3, 0, 1, 0, 0}, {3, 4}},
                         Cfg{{4, 3}, 0, {5, 2}, {3, 0, 1, 1, 3, 3, 2, 0, 3, 1}, {6, 3}}}) {  // src larger than idx
    OpCase c;
    c.name = "scatter_add x " + shape_str(cfg.x) + " dim " + std::to_string(cfg.dim) + " idx " + shape_str(cfg.idx_shape) + " src " + shape_str(cfg.src);
    c.inputs = {spec(cfg.x), index_spec(cfg.idx, cfg.idx_shape), spec(cfg.src)};
    c.op = [cfg](const std::vector<Tensor>& in) { return scatter_add(in[0], cfg.dim, in[1], in[2]); };
    c.reference = [cfg](const std::vector<Tensor>& in) {
      ref::Array out = ref::Array::of(in[0]), idx = ref::Array::of(in[1]), src = ref::Array::of(in[2]);
      for (int64_t f = 0; f < idx.numel(); ++f) {
        auto i = idx.index(f);
        const double v = src.at(i);
        i[cfg.dim] = int64_t(idx.v[f]);
        out.at(i) += v;
      }
      return out.tensor();
    };
    // Up to 4 f32 terms of |.| <= 1 summed in f32: 3 roundings of a value <= 4: 3 * 6e-8 * 4 < 1e-6.
    c.rtol = 0;
    c.atol = 1e-6;
    cases.push_back(c);
  }
  return cases;
}

}  // namespace

VIGT_OP_TEST("concat", concat_cases)
VIGT_OP_TEST("stack", stack_cases)
VIGT_OP_TEST("split", split_cases)
VIGT_OP_TEST("index_select", index_select_cases)
VIGT_OP_TEST("gather", gather_cases)
VIGT_OP_TEST("scatter_add", scatter_add_cases)

TEST_CASE("op/index ops hand values") {
  Tensor x = from_vector({10, 11, 12, 20, 21, 22}, {2, 3}, DType::f64).set_requires_grad();
  Tensor idx = from_vector({2, 0, 2}, {3}, DType::i64);
  Tensor y = index_select(x, 1, idx);
  CHECK(to_vector(y) == std::vector<double>{12, 10, 12, 22, 20, 22});
  backward(y, ones({2, 3}, DType::f64));
  CHECK(to_vector(x.grad()) == std::vector<double>{1, 0, 2, 1, 0, 2});  // index 2 picked twice

  Tensor g = gather(x.detach(), 0, from_vector({1, 0, 1}, {1, 3}, DType::i64));
  CHECK(to_vector(g) == std::vector<double>{20, 11, 22});

  Tensor s = scatter_add(zeros({2, 2}, DType::f64), 1, from_vector({1, 1, 0, 1}, {2, 2}, DType::i64), from_vector({1, 2, 3, 4}, {2, 2}, DType::f64));
  CHECK(to_vector(s) == std::vector<double>{0, 3, 3, 4});
}

TEST_CASE("op/index ops reject out-of-range indices with the index and the bound") {
  Tensor x = zeros({2, 3});
  auto message = [](auto fn) {
    try { fn(); } catch (const std::out_of_range& e) { return std::string(e.what()); }
    return std::string("no throw");
  };
  const std::string m1 = message([&] { index_select(x, 1, from_vector({0, 3}, {2}, DType::i64)); });
  CHECK(m1.find("index 3") != std::string::npos);
  CHECK(m1.find("size 3") != std::string::npos);
  const std::string m2 = message([&] { gather(x, 0, from_vector({-1, 0}, {1, 2}, DType::i64)); });
  CHECK(m2.find("index -1") != std::string::npos);
  CHECK(m2.find("size 2") != std::string::npos);
  CHECK(message([&] { scatter_add(x, 0, from_vector({2}, {1, 1}, DType::i64), ones({1, 1})); }).find("index 2") != std::string::npos);
  CHECK_THROWS_AS(index_select(x, 0, from_vector({0}, {1}, DType::i32)), std::invalid_argument);  // not i64
  CHECK_THROWS_AS(gather(x, 0, from_vector({0}, {1}, DType::i64)), std::invalid_argument);        // rank mismatch
  CHECK_THROWS_AS(concat({zeros({2, 3}), zeros({3, 3})}, 1), std::invalid_argument);
  CHECK_THROWS_AS(split(x, {1, 1}, 1), std::invalid_argument);
  CHECK_THROWS_AS(stack({zeros({2}), zeros({3})}, 0), std::invalid_argument);
}

TEST_CASE("op/index backward scatter-adds are bitwise identical at any thread count") {
  // Many repeats of few rows: every target row receives ~60 gradient rows, summed in index order.
  Generator gen(7);
  const int64_t n = 4000, rows = 64, cols = 300;  // 300 lines: 5 blocks of 64, split over threads
  std::vector<double> iv(n);
  for (int64_t i = 0; i < n; ++i) iv[i] = double(gen.next_u64() % rows);
  Tensor idx = from_vector(iv, {n}, DType::i64);
  Tensor gy = uniform({n, cols}, -1, 1, DType::f32, gen);
  Tensor gidx = from_vector(std::vector<double>(iv.begin(), iv.end()), {n, 1}, DType::i64);
  auto run = [&](int threads) {
    const int saved = omp_get_max_threads();
    omp_set_num_threads(threads);
    Tensor x = zeros({rows, cols}).set_requires_grad();
    backward(index_select(x, 0, idx), gy);
    Tensor x2 = zeros({rows, cols}).set_requires_grad();
    backward(gather(x2, 0, view::expand(gidx, {n, cols})), gy);
    omp_set_num_threads(saved);
    return std::make_pair(to_vector(x.grad()), to_vector(x2.grad()));
  };
  const auto one = run(1), many = run(4);
  CHECK(one.first == many.first);
  CHECK(one.second == many.second);
  CHECK(one.first == one.second);  // the two scatter-adds sum in the same (index) order
}
