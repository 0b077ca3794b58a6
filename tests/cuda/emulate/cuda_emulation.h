// Host emulation of the CUDA features the attention kernels use (kernels/cuda/attention*.cu), so the
// kernels' own source runs on a machine without a GPU (tests/cuda/test_cuda_attention_emulated.cpp; the
// sources are rewritten by transform.py: launches, shared memory, inline PTX -> the calls below).
//   threads       one fiber (ucontext) per CUDA thread of a block, all on the calling OS thread; blocks
//                 run one after another; inside a block the fibers take turns, each running until its
//                 next barrier (so every interleaving tested is barrier to barrier).
//   __syncthreads a barrier over the block's fibers; warp collectives (shfl, ldmatrix, mma) exchange
//                 through a per-warp buffer between two warp barriers, so every lane must take part
//                 (as the hardware's .sync forms require); a barrier some threads never reach is
//                 reported as a deadlock.
//   cp.async      queued per thread and performed at cp.async.wait_group, oldest group first: a read
//                 of shared memory before its wait sees the poison, not the data.
//   shared memory filled with 0xFF before each block (NaN as f32 and as bf16): a read of a word
//                 nothing wrote poisons the result.
//   ldmatrix, mma the PTX ISA's fragment layouts (ldmatrix .x4 [.trans] .b16; mma.m16n8k16.row.col
//                 f32.bf16.bf16.f32 and m16n8k8 f32.tf32.tf32.f32, products summed in f64 then rounded
//                 to f32; cvt.rna.tf32.f32).
// Checks: shared addresses in range, cp.async sources and ldmatrix rows 16-byte aligned, every
// cp.async group waited for before the kernel returns. What it cannot show: speed, bank conflicts,
// register limits, and races between threads (fibers switch only at barriers, so a missing barrier
// between a write and another thread's read may go unseen): compute-sanitizer racecheck on a GPU is
// still needed for those.
#pragma once
#include <cuda_bf16.h>
#include <cstdio>

#include <setjmp.h>
#include <ucontext.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

struct EmuIdx {
  unsigned x = 0, y = 0, z = 0;
};

namespace emu {

void yield();

// A barrier over `expected` fibers: the last to arrive releases the others (who wait by yielding).
struct Barrier {
  int expected = 0, arrived = 0;
  uint64_t gen = 0;
  void arrive_and_wait();
};

struct Warp {
  Barrier bar;
  uint64_t x[32][16];
};
struct Copy {
  void* dst;
  const void* src;
  int bytes;
};
struct Fiber {
  ucontext_t ctx;  // used once, to start it on its own stack; switches after that go through jb
  jmp_buf jb;
  bool started = false;
  char* stack = nullptr;
  bool done = false;
  const struct Barrier* waiting = nullptr;  // the barrier it waits at, and that barrier's generation then
  uint64_t wait_gen = 0;
  std::string error;
  std::vector<std::vector<Copy>> groups;  // committed cp.async groups, oldest first
  std::vector<Copy> open;
};
struct Block {
  int nthreads = 0;
  Barrier bar;
  std::vector<unsigned char> smem;
  std::vector<std::unique_ptr<Warp>> warps;
  ucontext_t sched;
};

// The emulated thread that runs (one OS thread runs every fiber, so plain globals suffice).
inline EmuIdx t_threadIdx, t_blockIdx;
inline dim3 t_blockDim, t_gridDim;
inline Block* t_block = nullptr;
inline Fiber* t_fiber = nullptr;
inline uint64_t g_events = 0;  // barrier releases and finished fibers: no change in a whole pass = deadlock
inline std::function<void()>* g_body = nullptr;
inline jmp_buf g_sched;  // the scheduler's resume point

// _setjmp/_longjmp switch (no signal-mask system call, unlike swapcontext).
inline void yield() {
  if (!_setjmp(t_fiber->jb)) _longjmp(g_sched, 1);
}
inline void Barrier::arrive_and_wait() {
  const uint64_t g = gen;
  if (++arrived == expected) {
    arrived = 0;
    ++gen;
    ++g_events;
    return;
  }
  t_fiber->waiting = this;  // the scheduler skips this fiber until the barrier moves on
  t_fiber->wait_gen = g;
  while (gen == g) yield();
  t_fiber->waiting = nullptr;
}

inline unsigned char* shared() { return t_block->smem.data(); }
inline void syncthreads() { t_block->bar.arrive_and_wait(); }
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
  t_fiber->open.push_back({dst, src, bytes});
}
inline void commit() {
  t_fiber->groups.push_back(std::move(t_fiber->open));
  t_fiber->open.clear();
}
inline void wait_group(int n) {
  auto& groups = t_fiber->groups;
  while (int(groups.size()) > n) {
    for (const Copy& c : groups.front()) {
      std::memset(c.dst, 0, 16);
      if (c.bytes > 0) std::memcpy(c.dst, c.src, size_t(c.bytes));
    }
    groups.erase(groups.begin());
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

inline void fiber_entry() {
  Fiber* f = t_fiber;
  try {
    (*g_body)();
    if (!f->groups.empty() || !f->open.empty()) f->error = "cp.async copies never waited for";
  } catch (const std::exception& e) {
    f->error = e.what();
  }
  f->done = true;
  ++g_events;
  _longjmp(g_sched, 1);  // never returns: its stack is dropped
}

// Runs every block of the grid in turn; inside a block, the fibers (one per thread) round-robin, each
// running until its next barrier. Fiber stacks are allocated once and reused.
template <typename K, typename... Args>
void launch(K kernel, dim3 grid, dim3 block, size_t smem, Args... args) {
  constexpr size_t kStack = size_t(256) << 10;
  static std::vector<std::unique_ptr<char[]>> stacks;
  const int nt = int(block.x);
  if (nt % 32 != 0) throw std::runtime_error("emu: block size not a multiple of 32");
  while (int(stacks.size()) < nt) stacks.emplace_back(new char[kStack]);
  std::vector<Fiber> fibers(static_cast<size_t>(nt));
  std::function<void()> body = [&] { kernel(args...); };
  for (unsigned by = 0; by < grid.y; ++by)
    for (unsigned bx = 0; bx < grid.x; ++bx) {
      Block b;
      b.nthreads = nt;
      b.bar.expected = nt;
      b.smem.assign(std::max<size_t>(smem, 16), 0xFF);
      for (int w = 0; w < nt / 32; ++w) {
        b.warps.push_back(std::make_unique<Warp>());
        b.warps.back()->bar.expected = 32;
      }
      t_block = &b;
      t_blockIdx = EmuIdx{bx, by, 0};
      t_blockDim = block;
      t_gridDim = grid;
      g_body = &body;
      for (int t = 0; t < nt; ++t) {
        Fiber& f = fibers[size_t(t)];
        f = Fiber{};
        f.stack = stacks[size_t(t)].get();
        getcontext(&f.ctx);
        f.ctx.uc_stack.ss_sp = f.stack;
        f.ctx.uc_stack.ss_size = kStack;
        f.ctx.uc_link = &b.sched;
        makecontext(&f.ctx, fiber_entry, 0);
      }
      int remaining = nt;
      while (remaining > 0) {
        const uint64_t before = g_events;
        for (int t = 0; t < nt; ++t) {
          Fiber& f = fibers[size_t(t)];
          if (f.done || (f.waiting && f.waiting->gen == f.wait_gen)) continue;
          t_fiber = &f;
          t_threadIdx = EmuIdx{unsigned(t), 0, 0};
          if (!_setjmp(g_sched)) {
            if (!f.started) {
              f.started = true;
              swapcontext(&b.sched, &f.ctx);
            } else {
              _longjmp(f.jb, 1);
            }
          }
          if (!f.error.empty()) throw std::runtime_error("emu kernel, thread " + std::to_string(t) + ": " + f.error);
          if (f.done) --remaining;
        }
        if (remaining > 0 && g_events == before)
          throw std::runtime_error("emu kernel: deadlock (a barrier that not every thread of the block or warp reaches)");
      }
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
namespace vigt::emucuda {
inline bool allow_tf32() { return false; }  // runtime.h's math mode: the emulated tests ask for variants by name
}  // namespace vigt::emucuda
#define VIGT_CUDA_CHECK(x) ((void)0)
