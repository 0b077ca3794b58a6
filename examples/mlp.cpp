// A 2-layer MLP learns to separate two interleaved spirals, with nothing but this project's
// tensors and autograd. The training step reads straight down: batch, forward, loss, zero grads,
// backward, update - the same five calls vigt-train makes for the full model.
//
//   ./build/examples/mlp [--steps 600] [--hidden 64] [--seed 1]
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>

#include "autograd/ops/ops.h"
#include "tensor/random.h"

using namespace vigt;

namespace {

// n points per class on two spirals, x [2n, 2], labels [2n] (0 / 1).
void make_spirals(int64_t n, Generator& gen, Tensor& x, Tensor& labels) {
  x = empty({2 * n, 2});
  labels = empty({2 * n});
  float* xp = x.data<float>();
  float* lp = labels.data<float>();
  for (int64_t i = 0; i < 2 * n; ++i) {
    const int64_t cls = i % 2;
    const double t = 0.25 + 3.0 * double(i / 2) / double(n);  // angle grows with radius
    const double r = t / 3.25;
    const double a = t * 2.2 + M_PI * double(cls);
    xp[2 * i + 0] = float(r * std::cos(a) + 0.02 * (gen.next_double() - 0.5));
    xp[2 * i + 1] = float(r * std::sin(a) + 0.02 * (gen.next_double() - 0.5));
    lp[i] = float(cls);
  }
}

struct Mlp {
  Tensor w1, b1, w2, b2, w3, b3;  // PyTorch Linear layout: w [out, in]

  Mlp(int64_t hidden, Generator& gen) {
    auto init = [&](int64_t out, int64_t in) {  // kaiming-uniform-like: U(-1/sqrt(in), 1/sqrt(in))
      const double bound = 1.0 / std::sqrt(double(in));
      return uniform({out, in}, -bound, bound, DType::f32, gen);
    };
    w1 = init(hidden, 2);
    w2 = init(hidden, hidden);
    w3 = init(1, hidden);
    b1 = zeros({hidden});
    b2 = zeros({hidden});
    b3 = zeros({1});
    for (Tensor* p : params()) p->set_requires_grad(true);
  }
  std::vector<Tensor*> params() { return {&w1, &b1, &w2, &b2, &w3, &b3}; }

  Tensor forward(const Tensor& x) {          // x [N, 2]
    Tensor h = tanh(linear(x, w1, b1));      // [N, H]
    h = tanh(linear(h, w2, b2));             // [N, H]
    return reshape(linear(h, w3, b3), {-1});  // [N] logits
  }
};

}  // namespace

int main(int argc, char** argv) {
  int64_t steps = 600, hidden = 64;
  uint64_t seed = 1;
  for (int i = 1; i + 1 < argc; i += 2) {
    if (!std::strcmp(argv[i], "--steps")) steps = std::atoll(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--hidden")) hidden = std::atoll(argv[i + 1]);
    else if (!std::strcmp(argv[i], "--seed")) seed = std::strtoull(argv[i + 1], nullptr, 10);
    else { std::fprintf(stderr, "unknown option %s (use --steps N --hidden H --seed S)\n", argv[i]); return 2; }
  }
  Generator gen(seed);
  Tensor x, labels;
  make_spirals(256, gen, x, labels);
  Mlp model(hidden, gen);

  // Adam, written out: the optimizer is four elementwise lines per parameter.
  const double lr = 0.01, beta1 = 0.9, beta2 = 0.999, eps = 1e-8;
  std::vector<Tensor> m, v;
  for (Tensor* p : model.params()) { m.push_back(zeros_like(*p)); v.push_back(zeros_like(*p)); }

  std::printf("2-layer MLP (%lld hidden) on two spirals, %lld points, full batch\n", (long long)hidden, (long long)x.size(0));
  double first_loss = 0, loss_value = 0;
  for (int64_t step = 1; step <= steps; ++step) {
    Tensor logits = model.forward(x);                                       // forward
    Tensor loss = binary_cross_entropy_with_logits(logits, labels);         // loss
    for (Tensor* p : model.params()) p->set_grad(Tensor());                  // zero grads
    backward(loss);                                                          // backward
    {                                                                        // update
      NoGradGuard no_grad;
      const double c1 = 1 - std::pow(beta1, double(step)), c2 = 1 - std::pow(beta2, double(step));
      auto ps = model.params();
      for (size_t i = 0; i < ps.size(); ++i) {
        const Tensor& g = ps[i]->grad();
        m[i] = m[i] * beta1 + g * (1 - beta1);
        v[i] = v[i] * beta2 + square(g) * (1 - beta2);
        axpy_(*ps[i], -lr, (m[i] / c1) / (sqrt(v[i] / c2) + eps));
      }
    }
    loss_value = loss.item();
    if (step == 1) first_loss = loss_value;
    if (step == 1 || step % 50 == 0 || step == steps) {
      NoGradGuard no_grad;
      const double acc = mean(to_dtype(eq(gt(model.forward(x), 0.0), gt(labels, 0.5)), DType::f32)).item();
      std::printf("step %4lld  loss %.4f  accuracy %.3f\n", (long long)step, loss_value, acc);
    }
  }
  std::printf("loss went from %.4f to %.4f\n", first_loss, loss_value);
  // The test (examples/mlp) holds the demo to learning something: at least halve the loss.
  return loss_value < 0.5 * first_loss ? 0 : 1;
}
