// grid_sample (bilinear; zeros and border padding; align_corners true and false): harness cases with
// gradients w.r.t. the input and the grid, hand-computed coordinate gradients, and exactness at the
// pixel centres (vigt-reference.md section 10, golden test 4).
#include <omp.h>

#include <cmath>
#include <stdexcept>

#include "autograd/ops/ops.h"
#include "op_harness.h"
#include "reference.h"
#include "tensor/random.h"

using namespace vigt;
using vigt::test::InputSpec;
using vigt::test::OpCase;

namespace {

// Naive f64 grid_sample from the definition: pixel coordinate, clamp (border), 4 taps, zeros outside.
ref::Array ref_grid_sample(const ref::Array& x, const ref::Array& grid, bool border, bool align_corners) {
  const int64_t N = x.shape[0], C = x.shape[1], H = x.shape[2], W = x.shape[3], HO = grid.shape[1], WO = grid.shape[2];
  auto coord = [&](double g, int64_t size) {
    double c = align_corners ? (g + 1) / 2 * double(size - 1) : ((g + 1) * double(size) - 1) / 2;
    if (border) c = std::min(std::max(c, 0.0), double(size - 1));
    return c;
  };
  ref::Array out({N, C, HO, WO});
  for (int64_t n = 0; n < N; ++n)
    for (int64_t i = 0; i < HO; ++i)
      for (int64_t j = 0; j < WO; ++j) {
        const double cx = coord(grid.at({n, i, j, 0}), W), cy = coord(grid.at({n, i, j, 1}), H);
        const double fx = std::floor(cx), fy = std::floor(cy), tx = cx - fx, ty = cy - fy;
        for (int64_t c = 0; c < C; ++c) {
          auto tap = [&](double yy, double xx) {
            const int64_t yi = int64_t(yy), xi = int64_t(xx);
            return (yy >= 0 && yi < H && xx >= 0 && xi < W) ? x.at({n, c, yi, xi}) : 0.0;
          };
          out.at({n, c, i, j}) = tap(fy, fx) * (1 - tx) * (1 - ty) + tap(fy, fx + 1) * tx * (1 - ty) + tap(fy + 1, fx) * (1 - tx) * ty +
                                 tap(fy + 1, fx + 1) * tx * ty;
        }
      }
  return out;
}

struct GsCfg {
  Shape x, grid;
  bool border, align_corners;
  double range;  // grid values uniform in [-range, range]: > 1 reaches outside the image
};

// f32 forward tolerance: an output is a convex combination of <= 4 values in [-1, 1] (a few u of
// rounding), but the pixel coordinate is computed in f32 from an f32 grid value: off by ~2u * size
// (<= 1e-6 at size 8), which moves the output by at most |tap difference| <= 2 times that per axis.
// atol 5e-6 covers both axes with margin.
std::vector<OpCase> grid_sample_cases() {
  const std::vector<GsCfg> cfgs = {
      {{1, 2, 3, 4}, {1, 2, 3, 2}, false, false, 1.3},
      {{2, 1, 4, 3}, {2, 3, 2, 2}, false, true, 1.3},
      {{1, 2, 4, 5}, {1, 3, 3, 2}, true, false, 1.4},
      {{1, 1, 3, 3}, {1, 2, 4, 2}, true, true, 1.3},
      {{1, 3, 8, 8}, {1, 1, 6, 2}, true, false, 1.1},  // the decoder's shape: points as a 1 x P grid
      {{2, 34, 4, 5}, {2, 1, 7, 2}, false, false, 1.2},  // points on CUDA: channels-last, lanes over 34 channels
  };
  std::vector<OpCase> cases;
  for (const auto& cfg : cfgs) {
    OpCase c;
    c.name = std::string("grid_sample ") + (cfg.border ? "border" : "zeros") + (cfg.align_corners ? " align_corners" : "") + " x" +
             shape_str(cfg.x) + " grid" + shape_str(cfg.grid);
    c.inputs = {InputSpec{cfg.x}, InputSpec{cfg.grid, -cfg.range, cfg.range}};
    c.op = [cfg](const std::vector<Tensor>& in) {
      return grid_sample(in[0], in[1], cfg.border ? GridSamplePadding::border : GridSamplePadding::zeros, cfg.align_corners);
    };
    c.reference = [cfg](const std::vector<Tensor>& in) {
      return ref_grid_sample(ref::Array::of(in[0]), ref::Array::of(in[1]), cfg.border, cfg.align_corners).tensor();
    };
    c.rtol = 1e-5;
    c.atol = 5e-6;
    cases.push_back(c);
  }
  return cases;
}

struct Sampled {
  double out;
  std::vector<double> grad_x, grad_grid;
};

// Samples x2x2 = [[1, 2], [4, 8]] at one grid point and backpropagates d out.
Sampled sample_2x2(double gx, double gy, GridSamplePadding padding, bool align_corners) {
  Tensor x = from_vector({1, 2, 4, 8}, {1, 1, 2, 2}, DType::f64).set_requires_grad();
  Tensor grid = from_vector({gx, gy}, {1, 1, 1, 2}, DType::f64).set_requires_grad();
  Tensor y = grid_sample(x, grid, padding, align_corners);
  backward(y);
  return {y.item(), to_vector(x.grad()), to_vector(grid.grad())};
}

void check_near(const std::vector<double>& got, const std::vector<double>& expected) {
  REQUIRE(got.size() == expected.size());
  // f64 arithmetic on values of order 1: a few ulps.
  for (size_t i = 0; i < got.size(); ++i) CHECK_MESSAGE(std::abs(got[i] - expected[i]) < 1e-14, "index " << i << ": got " << got[i] << ", expected " << expected[i]);
}

}  // namespace

VIGT_OP_TEST("grid_sample", grid_sample_cases)

TEST_CASE("op/grid_sample coordinate gradient on a 2x2 input (hand-computed)") {
  // x = [[1, 2], [4, 8]] (row y, column x).
  SUBCASE("align_corners=True, interior point") {
    // g = (0.2, -0.4): ix = (g + 1)/2 * (W - 1) = 0.6, iy = 0.3; d ix/d gx = d iy/d gy = 1/2.
    // out = 1*.4*.7 + 2*.6*.7 + 4*.4*.3 + 8*.6*.3 = 3.04
    // d out/d ix = (2 - 1)*.7 + (8 - 4)*.3 = 1.9  -> grid grad x = 0.95
    // d out/d iy = (4 - 1)*.4 + (8 - 2)*.6 = 4.8  -> grid grad y = 2.4
    const Sampled s = sample_2x2(0.2, -0.4, GridSamplePadding::zeros, true);
    CHECK(std::abs(s.out - 3.04) < 1e-14);
    check_near(s.grad_grid, {0.95, 2.4});
    check_near(s.grad_x, {0.28, 0.42, 0.12, 0.18});
  }
  SUBCASE("align_corners=False, zeros padding, half outside") {
    // g = (1, 0): ix = ((g + 1) W - 1)/2 = 1.5, iy = 0.5; d ix/d g = W/2 = 1. Taps at x = 2 are outside (0).
    // out = 2*.5*.5 + 8*.5*.5 = 2.5
    // d out/d ix = (0 - 2)*.5 + (0 - 8)*.5 = -5;  d out/d iy = (8 - 2)*.5 = 3
    const Sampled s = sample_2x2(1.0, 0.0, GridSamplePadding::zeros, false);
    CHECK(std::abs(s.out - 2.5) < 1e-14);
    check_near(s.grad_grid, {-5, 3});
    check_near(s.grad_x, {0, 0.25, 0, 0.25});
  }
  SUBCASE("border padding: the clamped coordinate gets no gradient") {
    // g = (1.5, 0): ix = 2 is clamped to 1 -> d/d gx = 0; iy = 0.5 -> out = (2 + 8)/2 = 5,
    // d out/d iy = 8 - 2 = 6 (times d iy/d gy = 1).
    const Sampled s = sample_2x2(1.5, 0.0, GridSamplePadding::border, false);
    CHECK(std::abs(s.out - 5) < 1e-14);
    check_near(s.grad_grid, {0, 6});
    check_near(s.grad_x, {0, 0.5, 0, 0.5});
    // Exactly on the border counts as clamped too (PyTorch's clip_coordinates_set_grad): g = 0.5 -> ix = 1.
    check_near(sample_2x2(0.5, 0.0, GridSamplePadding::border, false).grad_grid, {0, 6});
  }
}

TEST_CASE("op/grid_sample at the pixel centres returns the pixel values exactly (golden test 4)") {
  // align_corners=False: the centre of column j is g = (2j + 1)/W - 1 and ix = ((g + 1) W - 1)/2 = j.
  // With W, H powers of two every step is exact in binary floating point, so the weights are exactly
  // (1, 0, 0, 0) and the output must equal the input bit for bit (the BEV grid is 256 x 256).
  // align_corners=True: centres at g = 2j/(W - 1) - 1, exact when W - 1 is a power of two.
  struct Cfg { int64_t h, w; bool align_corners; };
  for (const Cfg cfg : {Cfg{8, 16, false}, Cfg{5, 9, true}}) {
    for (const DType dt : {DType::f32, DType::f64}) {
      for (const GridSamplePadding pad : {GridSamplePadding::zeros, GridSamplePadding::border}) {
        CAPTURE(cfg.h);
        CAPTURE(cfg.align_corners);
        Tensor x = uniform({1, 3, cfg.h, cfg.w}, -1, 1, dt);
        std::vector<double> g;
        for (int64_t i = 0; i < cfg.h; ++i)
          for (int64_t j = 0; j < cfg.w; ++j) {
            if (cfg.align_corners) {
              g.push_back(2.0 * double(j) / double(cfg.w - 1) - 1);
              g.push_back(2.0 * double(i) / double(cfg.h - 1) - 1);
            } else {
              g.push_back((2.0 * double(j) + 1) / double(cfg.w) - 1);
              g.push_back((2.0 * double(i) + 1) / double(cfg.h) - 1);
            }
          }
        const Tensor grid = from_vector(g, {1, cfg.h, cfg.w, 2}, dt);
        CHECK(to_vector(grid_sample(x, grid, pad, cfg.align_corners)) == to_vector(x));
      }
    }
  }
}

TEST_CASE("op/grid_sample gradients are the same at any thread count") {
  // The x-gradient is a scatter (many points add into one pixel): planes are owned by threads, so
  // the summation order - hence every bit - must not depend on how many threads run.
  Tensor x = uniform({2, 5, 16, 16}, -1, 1, DType::f32).set_requires_grad();
  Tensor grid = uniform({2, 48, 48, 2}, -1.1, 1.1, DType::f32).set_requires_grad();  // above the kernels' parallel threshold
  const Tensor w = uniform({2, 5, 48, 48}, -1, 1, DType::f32);
  auto run = [&](int threads) {
    const int before = omp_get_max_threads();
    omp_set_num_threads(threads);
    x.set_grad(Tensor());
    grid.set_grad(Tensor());
    backward(grid_sample(x, grid, GridSamplePadding::border, false), w);
    omp_set_num_threads(before);
    return std::make_pair(to_vector(x.grad()), to_vector(grid.grad()));
  };
  const auto one = run(1), three = run(3);
  CHECK(one.first == three.first);
  CHECK(one.second == three.second);
}

TEST_CASE("op/grid_sample rejects bad shapes") {
  CHECK_THROWS_WITH_AS(grid_sample(zeros({1, 1, 2, 2}), zeros({1, 2, 2, 3})), doctest::Contains("grid must be"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(grid_sample(zeros({2, 1, 2, 2}), zeros({1, 2, 2, 2})), doctest::Contains("batch"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(grid_sample(zeros({1, 2, 2}), zeros({1, 2, 2, 2})), doctest::Contains("grid_sample"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(grid_sample(zeros({1, 1, 2, 2}), zeros({1, 2, 2, 2}, DType::f64)), doctest::Contains("dtypes"), std::invalid_argument);
}

TEST_CASE("op/grid_sample of points reads channels-last and gives the plane path's bits at any thread count") {
  // The same 3000 points as a 1 x P grid (the points path: x read channels-last, the x-gradient
  // scattered into a channels-last accumulator, channels split in runs of 16 between threads) and as a
  // P x 1 grid (the plane path): every output and gradient bit must agree, at 1 and 2 threads. 40
  // channels: two full runs and a remainder; 3000 points: above the kernels' parallel thresholds.
  Generator gen(31);
  const Tensor x = uniform({2, 40, 24, 20}, -1, 1, DType::f32, gen);
  const Tensor pts = uniform({2, 3000, 2}, -1.1, 1.1, DType::f32, gen);
  const Tensor w = uniform({2, 40, 3000}, -1, 1, DType::f32, gen);
  auto run = [&](bool as_points, int threads) {
    const int before = omp_get_max_threads();
    omp_set_num_threads(threads);
    const Tensor xl = x.detach().set_requires_grad();
    const Tensor gl = (as_points ? reshape(pts, {2, 1, 3000, 2}) : reshape(pts, {2, 3000, 1, 2})).detach().set_requires_grad();
    const Tensor y = grid_sample(xl, gl, GridSamplePadding::border, false);
    backward(y, as_points ? reshape(w, {2, 40, 1, 3000}) : reshape(w, {2, 40, 3000, 1}));
    omp_set_num_threads(before);
    return std::vector<std::vector<double>>{to_vector(reshape(y, {2, 40, 3000})), to_vector(xl.grad()), to_vector(reshape(gl.grad(), {2, 3000, 2}))};
  };
  const auto plane = run(false, 1), points1 = run(true, 1), points2 = run(true, 2);
  for (int i = 0; i < 3; ++i) {
    CAPTURE(i);
    CHECK(points1[i] == plane[i]);
    CHECK(points2[i] == plane[i]);
  }
}
