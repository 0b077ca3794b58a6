// Host emulation of the CUDA features the attention kernels use (kernels/cuda/attention*.cu), so the
// kernels' own source runs on a machine without a GPU (tests/cuda/test_cuda_attention_emulated.cpp; the
// sources are rewritten by transform.py: launches, shared memory, inline PTX -> the calls below).
//   threads       one std::thread per CUDA thread of a block; blocks run one after another.
//   __syncthreads std::barrier over the block; warp collectives (shfl.xor, ldmatrix, mma) exchange
//                 through a per-warp buffer between two warp barriers, so every lane must take part
//                 (as the hardware's .sync forms require).
//   cp.async      queued per thread and performed at cp.async.wait_group, oldest group first: a read
//                 of shared memory before its wait sees the poison, not the data.
//   shared memory filled with 0xFF before each block (NaN as f32 and as bf16): a read of a word
//                 nothing wrote poisons the result.
//   ldmatrix, mma the PTX ISA's fragment layouts (ldmatrix .x4 [.trans] .b16; mma.m16n8k16.row.col
//                 f32.bf16.bf16.f32 and m16n8k8 f32.tf32.tf32.f32, products summed in f64 then rounded
//                 to f32; cvt.rna.tf32.f32).
// Checks: shared addresses in range, cp.async sources and ldmatrix rows 16-byte aligned, every
// cp.async group waited for before the kernel returns. What it cannot show: speed, bank conflicts,
// register limits, and races between threads (they run concurrently here, but not reliably
// interleaved): compute-sanitizer racecheck on a GPU is still needed for those.
#pragma once
#include <cuda_bf16.h>
#include <cstdio>

#include <algorithm>
#include <barrier>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

struct EmuIdx {
  unsigned x = 0, y = 0, z = 0;
};

namespace emu {

struct Warp {
  std::barrier<> bar{32};
  uint64_t x[32][16];
};
struct Block {
  int nthreads = 0;
  std::unique_ptr<std::barrier<>> bar;
  std::vector<unsigned char> smem;
  std::vector<std::unique_ptr<Warp>> warps;
};
struct Copy {
  void* dst;
  const void* src;
  int bytes;
};
inline thread_local EmuIdx t_threadIdx, t_blockIdx;
inline thread_local dim3 t_blockDim, t_gridDim;
inline thread_local Block* t_block = nullptr;
inline thread_local std::vector<std::vector<Copy>> t_groups;  // committed groups, oldest first
inline thread_local std::vector<Copy> t_open;

inline unsigned char* shared() { return t_block->smem.data(); }
inline void syncthreads() { t_block->bar->arrive_and_wait(); }
inline Warp& warp() { return *t_block->warps[t_threadIdx.x / 32]; }
inline int lane() { return int(t_threadIdx.x % 32); }

template <typename T>
T shfl_xor(T v, int o) {
  static_assert(sizeof(T) <= 8);
  Warp& w = warp();
  std::memcpy(&w.x[lane()][0], &v, sizeof(T));
  w.bar.arrive_and_wait();
  T r;
  std::memcpy(&r, &w.x[lane() ^ o][0], sizeof(T));
  w.bar.arrive_and_wait();
  return r;
}

inline uint32_t smem_offset(const void* p) {
  const auto d = static_cast<const unsigned char*>(p) - shared();
  if (d < 0 || size_t(d) >= t_block->smem.size()) throw std::runtime_error("emu: shared address out of range");
  return uint32_t(d);
}

inline void cp_async(void* dst, const void* src, int bytes) {
  if (static_cast<unsigned char*>(dst) < shared() || static_cast<unsigned char*>(dst) + 16 > shared() + t_block->smem.size())
    throw std::runtime_error("emu: cp.async destination outside shared memory");
  if ((reinterpret_cast<uintptr_t>(src) % 16) != 0 && bytes > 0) throw std::runtime_error("emu: cp.async source not 16-byte aligned");
  t_open.push_back({dst, src, bytes});
}
inline void commit() {
  t_groups.push_back(std::move(t_open));
  t_open.clear();
}
inline void wait_group(int n) {
  while (int(t_groups.size()) > n) {
    for (const Copy& c : t_groups.front()) {
      std::memset(c.dst, 0, 16);
      if (c.bytes > 0) std::memcpy(c.dst, c.src, size_t(c.bytes));
    }
    t_groups.erase(t_groups.begin());
  }
}

inline float bf(uint16_t h) {
  uint32_t u = uint32_t(h) << 16;
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

// ldmatrix.x4 (trans or not): lane l gives the row address of row l % 8 of matrix l / 8.
inline void ldmatrix(uint32_t (&r)[4], uint32_t addr, bool trans) {
  Warp& w = warp();
  w.x[lane()][0] = addr;
  w.bar.arrive_and_wait();
  const int l = lane();
  for (int i = 0; i < 4; ++i) {
    uint16_t e[2];
    for (int h = 0; h < 2; ++h) {
      int row, col;
      if (!trans) row = l / 4, col = 2 * (l % 4) + h;
      else row = 2 * (l % 4) + h, col = l / 4;
      const uint32_t a = uint32_t(w.x[8 * i + row][0]);
      if (a % 16 != 0) throw std::runtime_error("emu: ldmatrix row address not 16-byte aligned");
      std::memcpy(&e[h], shared() + a + 2 * col, 2);
    }
    r[i] = uint32_t(e[0]) | (uint32_t(e[1]) << 16);
  }
  w.bar.arrive_and_wait();
}

template <typename T>
T shfl(T v, int src) {
  static_assert(sizeof(T) <= 8);
  Warp& w = warp();
  std::memcpy(&w.x[lane()][0], &v, sizeof(T));
  w.bar.arrive_and_wait();
  T r;
  std::memcpy(&r, &w.x[src & 31][0], sizeof(T));
  w.bar.arrive_and_wait();
  return r;
}

inline float uint_as_float(uint32_t u) {
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}
// cvt.rna.tf32.f32: round to nearest (ties away from zero) to 10 mantissa bits, low 13 bits zero.
inline uint32_t cvt_tf32(float x) {
  uint32_t u;
  std::memcpy(&u, &x, 4);
  if ((u & 0x7f800000u) == 0x7f800000u) return u;  // inf / nan unchanged
  return (u + 0x1000u) & 0xffffe000u;
}

// mma.m16n8k8.row.col f32 += tf32 * tf32 (the unit reads the top 19 bits of each operand).
inline void mma_tf32(float (&c)[4], const uint32_t (&a)[4], uint32_t b0, uint32_t b1) {
  Warp& w = warp();
  const int l = lane();
  for (int i = 0; i < 4; ++i) w.x[l][i] = a[i];
  w.x[l][4] = b0, w.x[l][5] = b1;
  w.bar.arrive_and_wait();
  float A[16][8], B[8][8];
  for (int ln = 0; ln < 32; ++ln) {
    const int g = ln / 4, t = ln % 4;
    for (int i = 0; i < 4; ++i) A[(i & 1) ? g + 8 : g][(i & 2) ? t + 4 : t] = uint_as_float(uint32_t(w.x[ln][i]) & 0xffffe000u);
    for (int i = 0; i < 2; ++i) B[i ? t + 4 : t][g] = uint_as_float(uint32_t(w.x[ln][4 + i]) & 0xffffe000u);
  }
  w.bar.arrive_and_wait();
  const int g = l / 4, t = l % 4;
  for (int i = 0; i < 4; ++i) {
    const int row = i < 2 ? g : g + 8, col = 2 * t + (i & 1);
    double s = 0;
    for (int k = 0; k < 8; ++k) s += double(A[row][k]) * double(B[k][col]);
    c[i] = float(double(c[i]) + s);
  }
}

// mma.m16n8k16.row.col f32 += bf16 * bf16.
inline void mma_bf16(float (&c)[4], const uint32_t (&a)[4], uint32_t b0, uint32_t b1) {
  Warp& w = warp();
  const int l = lane();
  for (int i = 0; i < 4; ++i) w.x[l][i] = a[i];
  w.x[l][4] = b0, w.x[l][5] = b1;
  w.bar.arrive_and_wait();
  float A[16][16], B[16][8];
  for (int ln = 0; ln < 32; ++ln) {
    const int g = ln / 4, t = ln % 4;
    for (int i = 0; i < 8; ++i) {  // a halves
      const uint32_t reg = uint32_t(w.x[ln][i / 2]);
      const uint16_t h = uint16_t(i % 2 ? reg >> 16 : reg & 0xffff);
      const int row = (i < 2 || (i >= 4 && i < 6)) ? g : g + 8;
      const int col = 2 * t + (i & 1) + (i >= 4 ? 8 : 0);
      A[row][col] = bf(h);
    }
    for (int i = 0; i < 4; ++i) {
      const uint32_t reg = uint32_t(w.x[ln][4 + i / 2]);
      const uint16_t h = uint16_t(i % 2 ? reg >> 16 : reg & 0xffff);
      const int row = 2 * t + (i & 1) + (i >= 2 ? 8 : 0);
      B[row][g] = bf(h);
    }
  }
  w.bar.arrive_and_wait();
  const int g = l / 4, t = l % 4;
  for (int i = 0; i < 4; ++i) {
    const int row = i < 2 ? g : g + 8, col = 2 * t + (i & 1);
    double s = 0;
    for (int k = 0; k < 16; ++k) s += double(A[row][k]) * double(B[k][col]);
    c[i] = float(double(c[i]) + s);
  }
}

template <typename K, typename... Args>
void launch(K kernel, dim3 grid, dim3 block, size_t smem, Args... args) {
  const int nt = int(block.x);
  if (nt % 32 != 0) throw std::runtime_error("emu: block size not a multiple of 32");
  for (unsigned by = 0; by < grid.y; ++by)
    for (unsigned bx = 0; bx < grid.x; ++bx) {
      Block b;
      b.nthreads = nt;
      b.bar = std::make_unique<std::barrier<>>(nt);
      b.smem.assign(std::max<size_t>(smem, 16), 0xFF);
      for (int w = 0; w < nt / 32; ++w) b.warps.push_back(std::make_unique<Warp>());
      std::vector<std::thread> ts;
      std::vector<std::string> errors(static_cast<size_t>(nt));
      for (int t = 0; t < nt; ++t)
        ts.emplace_back([&, t] {
          t_threadIdx = EmuIdx{unsigned(t), 0, 0};
          t_blockIdx = EmuIdx{bx, by, 0};
          t_blockDim = block;
          t_gridDim = grid;
          t_block = &b;
          t_groups.clear();
          t_open.clear();
          try {
            kernel(args...);
            if (!t_groups.empty() || !t_open.empty()) errors[size_t(t)] = "cp.async copies never waited for";
          } catch (const std::exception& e) {
            errors[size_t(t)] = e.what();
            fprintf(stderr, "emu thread %d: %s\n", t, e.what());
            std::abort();  // a thrown thread would deadlock the barriers
          }
        });
      for (auto& th : ts) th.join();
      for (auto& e : errors)
        if (!e.empty()) throw std::runtime_error("emu kernel: " + e);
    }
}

}  // namespace emu

#define threadIdx emu::t_threadIdx
#define blockIdx emu::t_blockIdx
#define blockDim emu::t_blockDim
#define gridDim emu::t_gridDim
// cuda_bf16.h (host_defines.h) gives these their host meanings already; plain functions here.
#undef __global__
#undef __device__
#undef __host__
#undef __forceinline__
#undef __launch_bounds__
#define __global__
#define __device__
#define __host__
#define __forceinline__ inline
#define __launch_bounds__(...)
#define __syncthreads() emu::syncthreads()
#define __shfl_xor_sync(m, v, o) emu::shfl_xor(v, o)
#define emu_shfl_sync(m, v, src) emu::shfl(v, src)
using std::max;
using std::min;

namespace vigt::emucuda::detail {
inline void check_launch(const char*) {}
inline constexpr int kThreads = 256;
inline unsigned grid_for(int64_t n, int threads = kThreads) {
  const int64_t blocks = (n + threads - 1) / threads;
  return unsigned(blocks < 1 ? 1 : (blocks > 65536 ? 65536 : blocks));
}
}  // namespace vigt::cuda::detail
#define VIGT_CUDA_CHECK(x) ((void)0)
