// nn::ConstantCache: one value per key, made once with gradients off, remade when its stamp changes.
#include <doctest/doctest.h>

#include <thread>
#include <tuple>
#include <vector>

#include "autograd/ops/ops.h"
#include "nn/constant_cache.h"

using namespace vigt;

TEST_CASE("constant_cache/one value per key, made once, shared") {
  nn::ConstantCache<std::tuple<int64_t, Device>, Tensor> cache;
  int made = 0;
  auto make = [&](int64_t n) { return [&made, n] { ++made; return full({n}, double(n)); }; };
  const Tensor a = cache.get({3, Device::cpu}, make(3));
  const Tensor b = cache.get({3, Device::cpu}, make(3));
  const Tensor c = cache.get({4, Device::cpu}, make(4));
  CHECK(made == 2);
  CHECK(a.raw_data() == b.raw_data());  // the same tensor, not an equal copy
  CHECK(to_vector(c) == std::vector<double>{4, 4, 4, 4});
}

TEST_CASE("constant_cache/a changed stamp remakes the entry, values never record a graph") {
  nn::ConstantCache<int, Tensor, int> cache;
  Tensor w = full({2}, 1.0);
  w.set_requires_grad(true);
  int made = 0;
  auto make = [&] { ++made; return w * 2.0; };
  const Tensor first = cache.get(0, make, /*stamp=*/1);
  CHECK_FALSE(first.requires_grad());  // made under NoGradGuard although w requires grad
  cache.get(0, make, 1);
  CHECK(made == 1);
  cache.get(0, make, 2);
  CHECK(made == 2);
}

TEST_CASE("constant_cache/concurrent callers all get the one value") {
  nn::ConstantCache<int, Tensor> cache;
  std::vector<const void*> seen(8);
  std::vector<std::thread> threads;
  for (size_t t = 0; t < seen.size(); ++t)
    threads.emplace_back([&, t] { seen[t] = cache.get(7, [] { return full({16}, 7.0); }).raw_data(); });
  for (auto& th : threads) th.join();
  for (const void* p : seen) CHECK(p == seen[0]);
}
