#pragma once
// Small fixed-size geometry for the synthetic generator: 3-vectors, 3x3 rotations, rigid
// transforms, plus the deterministic random and noise helpers every part of the generator shares.
//
// Why not Eigen: the generator's hot loops (ray casting, voxel DDA) want plain inline structs the
// compiler can keep in registers, and nothing here needs more than a 3x3.
//
// All randomness goes through vigt::Generator / vigt::philox4x32 (tensor/random.h): a draw is a
// pure function of (key, counter), so the output never depends on thread count or call order
// across samples. Normal draws use our own Box-Muller (std::*_distribution differs between
// standard libraries; domain.md 5.1).
#include <array>
#include <cmath>
#include <cstdint>

#include "tensor/random.h"

namespace vigt::synth {

constexpr double kPi = 3.14159265358979323846;
inline double deg2rad(double d) { return d * (kPi / 180.0); }

struct Vec3 {
  double x = 0, y = 0, z = 0;
  Vec3() = default;
  constexpr Vec3(double x_, double y_, double z_) : x(x_), y(y_), z(z_) {}
  Vec3 operator+(const Vec3& o) const { return {x + o.x, y + o.y, z + o.z}; }
  Vec3 operator-(const Vec3& o) const { return {x - o.x, y - o.y, z - o.z}; }
  Vec3 operator*(double s) const { return {x * s, y * s, z * s}; }
  Vec3 operator-() const { return {-x, -y, -z}; }
  double operator[](int i) const { return i == 0 ? x : (i == 1 ? y : z); }
};
inline Vec3 mul(const Vec3& a, const Vec3& b) { return {a.x * b.x, a.y * b.y, a.z * b.z}; }
inline double dot(const Vec3& a, const Vec3& b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline Vec3 cross(const Vec3& a, const Vec3& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
inline double norm(const Vec3& a) { return std::sqrt(dot(a, a)); }
inline Vec3 normalized(const Vec3& a) { return a * (1.0 / norm(a)); }

// Row-major 3x3; m[r][c].
struct Mat3 {
  double m[3][3] = {{1, 0, 0}, {0, 1, 0}, {0, 0, 1}};
  Vec3 operator*(const Vec3& v) const {
    return {m[0][0] * v.x + m[0][1] * v.y + m[0][2] * v.z, m[1][0] * v.x + m[1][1] * v.y + m[1][2] * v.z,
            m[2][0] * v.x + m[2][1] * v.y + m[2][2] * v.z};
  }
  Mat3 operator*(const Mat3& o) const {
    Mat3 r;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) r.m[i][j] = m[i][0] * o.m[0][j] + m[i][1] * o.m[1][j] + m[i][2] * o.m[2][j];
    return r;
  }
  Mat3 transposed() const {
    Mat3 r;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) r.m[i][j] = m[j][i];
    return r;
  }
  Vec3 col(int c) const { return {m[0][c], m[1][c], m[2][c]}; }
};

// Right-handed rotations about the axes, angles in radians.
inline Mat3 rot_x(double a) {
  Mat3 r;
  const double c = std::cos(a), s = std::sin(a);
  r.m[1][1] = c, r.m[1][2] = -s, r.m[2][1] = s, r.m[2][2] = c;
  return r;
}
inline Mat3 rot_y(double a) {
  Mat3 r;
  const double c = std::cos(a), s = std::sin(a);
  r.m[0][0] = c, r.m[0][2] = s, r.m[2][0] = -s, r.m[2][2] = c;
  return r;
}
inline Mat3 rot_z(double a) {
  Mat3 r;
  const double c = std::cos(a), s = std::sin(a);
  r.m[0][0] = c, r.m[0][1] = -s, r.m[1][0] = s, r.m[1][1] = c;
  return r;
}

// [p_to] = R [p_from] + t.
struct Rigid {
  Mat3 R;
  Vec3 t;
  Vec3 apply(const Vec3& p) const { return R * p + t; }
  Vec3 rotate(const Vec3& v) const { return R * v; }
  Rigid inverse() const {
    Rigid r;
    r.R = R.transposed();
    r.t = -(r.R * t);
    return r;
  }
  Rigid operator*(const Rigid& o) const { return {R * o.R, R * o.t + t}; }
};

// splitmix64 finaliser: decorrelates seeds built from (seed, index, stream).
inline uint64_t mix64(uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}
inline uint64_t mix64(uint64_t a, uint64_t b) { return mix64(a ^ mix64(b + 0x632BE59BD9B4E019ull)); }

// Uniform in [0, 1) from 32 random bits (24-bit resolution is plenty for noise and jitter).
inline double unit_from_u32(uint32_t r) { return double(r >> 8) * (1.0 / 16777216.0); }
// Standard normal from two 32-bit draws (Box-Muller, first output).
inline double normal_from_u32(uint32_t a, uint32_t b) {
  const double u1 = (double(a >> 8) + 1.0) * (1.0 / 16777217.0);  // (0, 1]: log is finite
  const double u2 = unit_from_u32(b);
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(2.0 * kPi * u2);
}

// Scalar random decisions of the scene grammar and the rigs: a Philox stream with helpers.
class Rng {
 public:
  explicit Rng(uint64_t key) : gen_(key) {}
  double uniform() { return gen_.next_double(); }
  double uniform(double lo, double hi) { return lo + (hi - lo) * uniform(); }
  double symmetric(double half_range) { return uniform(-half_range, half_range); }
  // Integer in [lo, hi] inclusive.
  int64_t integer(int64_t lo, int64_t hi) {
    return lo + int64_t(gen_.next_u64() % uint64_t(hi - lo + 1));
  }
  bool bernoulli(double p) { return uniform() < p; }
  double normal() {
    const uint64_t r = gen_.next_u64();
    return normal_from_u32(uint32_t(r >> 32), uint32_t(r));
  }

 private:
  Generator gen_;
};

// Hash of an integer lattice point -> [0, 1). Used by the value-noise textures.
inline double lattice_hash(int64_t ix, int64_t iy, int64_t iz, uint64_t seed) {
  uint64_t h = seed ^ (uint64_t(ix) * 0x9E3779B185EBCA87ull) ^ (uint64_t(iy) * 0xC2B2AE3D27D4EB4Full) ^
               (uint64_t(iz) * 0x165667B19E3779F9ull);
  h = mix64(h);
  return double(h >> 11) * (1.0 / 9007199254740992.0);
}

// 2-D value noise in [0, 1): smooth (C1) interpolation of lattice hashes, lattice spacing 1.
inline double value_noise(double x, double y, uint64_t seed) {
  const double fx = std::floor(x), fy = std::floor(y);
  const int64_t ix = int64_t(fx), iy = int64_t(fy);
  double tx = x - fx, ty = y - fy;
  tx = tx * tx * (3 - 2 * tx);
  ty = ty * ty * (3 - 2 * ty);
  const double a = lattice_hash(ix, iy, 0, seed), b = lattice_hash(ix + 1, iy, 0, seed);
  const double c = lattice_hash(ix, iy + 1, 0, seed), d = lattice_hash(ix + 1, iy + 1, 0, seed);
  return (a + (b - a) * tx) + ((c + (d - c) * tx) - (a + (b - a) * tx)) * ty;
}

// Two octaves of value noise at a metric scale `period` (metres per lattice cell).
inline double fbm2(double x, double y, double period, uint64_t seed) {
  const double s = 1.0 / period;
  return 0.65 * value_noise(x * s, y * s, seed) + 0.35 * value_noise(x * s * 2.7, y * s * 2.7, seed ^ 0x5bd1e995u);
}

inline double clamp01(double v) { return v < 0 ? 0 : (v > 1 ? 1 : v); }
inline double smooth_step(double e0, double e1, double x) {
  const double t = clamp01((x - e0) / (e1 - e0));
  return t * t * (3 - 2 * t);
}

}  // namespace vigt::synth
