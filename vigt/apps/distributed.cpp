#include "vigt/apps/distributed.h"

#include <algorithm>
#include <chrono>
#include <climits>
#include <condition_variable>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <functional>
#include <future>
#include <mutex>
#include <stdexcept>
#include <thread>

#ifdef VIGT_HAVE_MPI
#define OMPI_SKIP_MPICXX 1  // the C API only: the C++ bindings are deprecated and not always built
#define MPICH_SKIP_MPICXX 1
#include <mpi.h>
#endif
#ifdef VIGT_HAVE_NCCL
#include <cuda_runtime.h>
#include <nccl.h>
#endif

namespace vigt::apps {

namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

int env_int(const char* name, int fallback) {
  const char* v = std::getenv(name);
  if (!v || !*v) return fallback;
  char* end = nullptr;
  const long x = std::strtol(v, &end, 10);
  return (end && *end == '\0') ? int(x) : fallback;
}

bool has_env(const char* name) {
  const char* v = std::getenv(name);
  return v && *v;
}

[[noreturn]] void print_and_exit(int rank, int world, const std::string& message, int code) {
  std::fprintf(stderr, "\nvigt-train: rank %d of %d: %s\n", rank, world, message.c_str());
  std::fflush(stderr);
  std::fflush(stdout);
  // _Exit, not exit: static destructors could block on a communication thread stuck in a
  // collective. A process that ends without MPI_Finalize makes mpirun / srun end the whole job.
  std::_Exit(code);
}

// One process, world of one: every collective is the identity.
class SingleCommunicator final : public Communicator {
 public:
  int rank() const override { return 0; }
  int world_size() const override { return 1; }
  std::string backend() const override { return "single"; }
  void barrier() override {}
  void all_reduce_sum(float*, size_t) override {}
  void all_reduce_sum(double*, size_t) override {}
  std::unique_ptr<CommWork> all_reduce_sum_async(float*, size_t) override {
    struct Done final : CommWork {
      void wait() override {}
    };
    return std::make_unique<Done>();
  }
  void broadcast(void*, size_t, int root) override {
    if (root != 0) throw std::invalid_argument("broadcast: root " + std::to_string(root) + " in a world of 1");
  }
  std::vector<std::string> all_gather(const std::string& value) override { return {value}; }
  [[noreturn]] void abort(const std::string& message, int code) override { print_and_exit(0, 1, message, code); }
  CommStats stats() const override { return {}; }
};

#ifdef VIGT_HAVE_MPI

// MPI ranks. Every MPI call, MPI_Init_thread and MPI_Finalize included, runs on one worker thread
// that this class owns, so the MPI library only ever sees one thread (MPI_THREAD_FUNNELED is
// enough), the training thread never blocks inside MPI, and a bucket's all-reduce proceeds while
// the backward pass computes the next one. Collectives are the nonblocking ones (MPI_Iallreduce,
// ...), polled with MPI_Test and a short sleep: a blocking MPI call busy-polls a core at 100 %,
// which on CPU ranks would be taken from the backward it is meant to overlap. The polling loop is
// also the watchdog: a collective that is not complete after timeout_s ends the job with a message.
class MpiCommunicator final : public Communicator {
 public:
  explicit MpiCommunicator(double timeout_s) : timeout_s_(timeout_s) {
    std::promise<void> ready;
    std::future<void> ready_f = ready.get_future();
    worker_ = std::thread([this, &ready] { run(ready); });
    try {
      ready_f.get();
    } catch (...) {
      worker_.join();
      throw;
    }
  }
  ~MpiCommunicator() override { finalize(); }

  int rank() const override { return rank_; }
  int world_size() const override { return world_; }
  std::string backend() const override { return "mpi"; }

  void barrier() override {
    wait_backstop(submit([this] {
      MPI_Request r;
      MPI_Ibarrier(MPI_COMM_WORLD, &r);
      poll(&r, "barrier");
    }));
  }

  void all_reduce_sum(float* data, size_t count) override { all_reduce_sum_async(data, count)->wait(); }

  void all_reduce_sum(double* data, size_t count) override {
    chunked("all_reduce_sum(f64)", count, sizeof(double), [this, data](size_t off, int n, MPI_Request* r) {
      MPI_Iallreduce(MPI_IN_PLACE, data + off, n, MPI_DOUBLE, MPI_SUM, MPI_COMM_WORLD, r);
    });
  }

  std::unique_ptr<CommWork> all_reduce_sum_async(float* data, size_t count) override {
    struct Work final : CommWork {
      std::future<void> done;
      double backstop_s;
      MpiCommunicator* self;
      void wait() override {
        if (!done.valid()) return;
        // The worker enforces the deadline itself; this only catches a worker stuck inside MPI.
        if (done.wait_for(std::chrono::duration<double>(backstop_s)) != std::future_status::ready)
          self->abort("an all-reduce did not return from MPI within " + std::to_string(int(backstop_s)) + " s", 3);
        done.get();
      }
    };
    auto w = std::make_unique<Work>();
    w->backstop_s = timeout_s_ + 60;
    w->self = this;
    w->done = submit([this, data, count] {
      {
        std::lock_guard<std::mutex> lock(stats_mutex_);
        stats_bytes_ += int64_t(count * sizeof(float));
      }
      chunked_here("all_reduce_sum(f32)", count, sizeof(float), [data](size_t off, int n, MPI_Request* r) {
        MPI_Iallreduce(MPI_IN_PLACE, data + off, n, MPI_FLOAT, MPI_SUM, MPI_COMM_WORLD, r);
      });
    });
    return w;
  }

  void broadcast(void* data, size_t bytes, int root) override {
    if (root < 0 || root >= world_) throw std::invalid_argument("broadcast: root " + std::to_string(root) + " in a world of " + std::to_string(world_));
    char* p = static_cast<char*>(data);
    chunked("broadcast", bytes, 1, [p, root](size_t off, int n, MPI_Request* r) { MPI_Ibcast(p + off, n, MPI_BYTE, root, MPI_COMM_WORLD, r); });
  }

  std::vector<std::string> all_gather(const std::string& value) override {
    std::vector<std::string> out;
    wait_backstop(submit([&] {
      long long mine = (long long)value.size();
      std::vector<long long> lengths(static_cast<size_t>(world_));
      MPI_Request r;
      MPI_Iallgather(&mine, 1, MPI_LONG_LONG, lengths.data(), 1, MPI_LONG_LONG, MPI_COMM_WORLD, &r);
      poll(&r, "all_gather (lengths)");
      std::vector<int> counts(static_cast<size_t>(world_)), displs(static_cast<size_t>(world_));
      long long total = 0;
      for (int i = 0; i < world_; ++i) {
        if (lengths[size_t(i)] > INT_MAX || total + lengths[size_t(i)] > INT_MAX)
          abort("all_gather: strings over 2 GiB in total (it is meant for hashes and short messages)", 3);
        counts[size_t(i)] = int(lengths[size_t(i)]);
        displs[size_t(i)] = int(total);
        total += lengths[size_t(i)];
      }
      std::string all(size_t(total), '\0');
      MPI_Iallgatherv(value.data(), int(value.size()), MPI_CHAR, all.data(), counts.data(), displs.data(), MPI_CHAR, MPI_COMM_WORLD, &r);
      poll(&r, "all_gather");
      for (int i = 0; i < world_; ++i) out.push_back(all.substr(size_t(displs[size_t(i)]), size_t(counts[size_t(i)])));
    }));
    return out;
  }

  [[noreturn]] void abort(const std::string& message, int code) override {
    std::fprintf(stderr, "\nvigt-train: rank %d of %d: %s\n", rank_, world_, message.c_str());
    std::fflush(stderr);
    // MPI_Abort may only be called from the MPI thread (FUNNELED) unless MPI gave MULTIPLE; with
    // either, ending the process without MPI_Finalize makes the launcher end every rank.
    if (std::this_thread::get_id() == worker_.get_id() || thread_level_ == MPI_THREAD_MULTIPLE) MPI_Abort(MPI_COMM_WORLD, code);
    std::_Exit(code);
  }

  void finalize() override {
    if (!worker_.joinable()) return;
    {
      std::lock_guard<std::mutex> lock(mutex_);
      stopping_ = true;
    }
    cv_.notify_all();
    worker_.join();
  }

  CommStats stats() const override {
    std::lock_guard<std::mutex> lock(stats_mutex_);
    return {stats_busy_s_, stats_collectives_, stats_bytes_};
  }

 private:
  void run(std::promise<void>& ready) {
    int provided = 0;
    if (MPI_Init_thread(nullptr, nullptr, MPI_THREAD_FUNNELED, &provided) != MPI_SUCCESS) {
      ready.set_exception(std::make_exception_ptr(std::runtime_error("MPI_Init_thread failed")));
      return;
    }
    thread_level_ = provided;
    MPI_Comm_rank(MPI_COMM_WORLD, &rank_);
    MPI_Comm_size(MPI_COMM_WORLD, &world_);
    ready.set_value();
    for (;;) {
      std::function<void()> task;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        cv_.wait(lock, [this] { return stopping_ || !tasks_.empty(); });
        if (tasks_.empty()) break;  // stopping, and every queued collective has run
        task = std::move(tasks_.front());
        tasks_.pop_front();
      }
      task();
    }
    MPI_Finalize();
  }

  // Queues `fn` for the worker; the future reports its completion (or its exception).
  std::future<void> submit(std::function<void()> fn) {
    auto task = std::make_shared<std::packaged_task<void()>>(std::move(fn));
    std::future<void> f = task->get_future();
    {
      std::lock_guard<std::mutex> lock(mutex_);
      if (stopping_) throw std::logic_error("a collective after finalize()");
      tasks_.emplace_back([task] { (*task)(); });
    }
    cv_.notify_one();
    return f;
  }

  void wait_backstop(std::future<void> f) {
    if (f.wait_for(std::chrono::duration<double>(timeout_s_ + 60)) != std::future_status::ready)
      abort("a collective did not return from MPI within " + std::to_string(int(timeout_s_ + 60)) + " s", 3);
    f.get();
  }

  // On the worker: polls one request to completion, ending the job at the deadline.
  void poll(MPI_Request* request, const char* what) {
    const auto t0 = Clock::now();
    int done = 0;
    auto nap = std::chrono::microseconds(5);
    for (;;) {
      MPI_Test(request, &done, MPI_STATUS_IGNORE);
      if (done) break;
      if (seconds_since(t0) > timeout_s_) {
        char msg[512];
        std::snprintf(msg, sizeof msg,
                      "%s: no progress for %.0f s (another rank died, hangs, or took a different path: see its own "
                      "output; raise --comm-timeout if a step is legitimately that uneven)",
                      what, timeout_s_);
        abort(msg, 3);
      }
      std::this_thread::sleep_for(nap);
      nap = std::min(nap * 2, std::chrono::microseconds(500));  // quick for small messages, cheap while waiting
    }
    std::lock_guard<std::mutex> lock(stats_mutex_);
    stats_busy_s_ += seconds_since(t0);
    stats_collectives_++;
  }

  // MPI counts are ints: a long buffer goes in pieces of at most 2^30 elements.
  template <typename Start>
  void chunked_here(const char* what, size_t count, size_t, Start start) {
    const size_t piece = size_t(1) << 30;
    for (size_t off = 0; off < count; off += piece) {
      MPI_Request r;
      start(off, int(std::min(piece, count - off)), &r);
      poll(&r, what);
    }
  }
  template <typename Start>
  void chunked(const char* what, size_t count, size_t elem, Start start) {
    wait_backstop(submit([this, what, count, elem, start] { chunked_here(what, count, elem, start); }));
  }

  double timeout_s_;
  int rank_ = 0, world_ = 1, thread_level_ = 0;
  std::thread worker_;
  std::mutex mutex_;
  std::condition_variable cv_;
  std::deque<std::function<void()>> tasks_;
  bool stopping_ = false;
  mutable std::mutex stats_mutex_;
  double stats_busy_s_ = 0;
  int64_t stats_collectives_ = 0;
  int64_t stats_bytes_ = 0;
};

#endif  // VIGT_HAVE_MPI

#ifdef VIGT_HAVE_NCCL

// GPU ranks: one process per GPU, gradients all-reduced by NCCL on a stream of their own;
// rank/size, the ncclUniqueId and every host-side collective (barrier, all-gather, f64 control
// data) go through the MPI communicator it was bootstrapped from. The communicator is created
// non-blocking (NCCL >= 2.14), so init and collectives can be polled against the deadline and
// aborted (ncclCommAbort) instead of hanging on a dead peer.
class NcclCommunicator final : public Communicator {
 public:
  NcclCommunicator(std::unique_ptr<Communicator> bootstrap, int local_rank, double timeout_s)
      : boot_(std::move(bootstrap)), timeout_s_(timeout_s) {
    int devices = 0;
    check_cuda(cudaGetDeviceCount(&devices), "cudaGetDeviceCount");
    if (devices == 0) throw std::runtime_error("nccl: no CUDA device visible to rank " + std::to_string(boot_->rank()));
    if (local_rank >= devices)
      throw std::runtime_error("nccl: rank " + std::to_string(boot_->rank()) + " has local rank " + std::to_string(local_rank) + " but its node shows " +
                               std::to_string(devices) + " GPU(s): start one process per GPU (mpirun -np <GPUs per node> per node)");
    device_ = local_rank;
    check_cuda(cudaSetDevice(device_), "cudaSetDevice");
    ncclUniqueId id;
    if (boot_->rank() == 0) check_nccl(ncclGetUniqueId(&id), "ncclGetUniqueId");
    boot_->broadcast(&id, sizeof id, 0);
#if NCCL_VERSION_CODE >= NCCL_VERSION(2, 14, 0)
    ncclConfig_t config = NCCL_CONFIG_INITIALIZER;
    config.blocking = 0;
    check_nccl(ncclCommInitRankConfig(&comm_, boot_->world_size(), id, boot_->rank(), &config), "ncclCommInitRankConfig");
    wait_comm("ncclCommInitRank", Clock::now());
#else
    check_nccl(ncclCommInitRank(&comm_, boot_->world_size(), id, boot_->rank()), "ncclCommInitRank");
#endif
    check_cuda(cudaStreamCreateWithFlags(&stream_, cudaStreamNonBlocking), "cudaStreamCreate");
  }
  ~NcclCommunicator() override { finalize(); }

  int rank() const override { return boot_->rank(); }
  int world_size() const override { return boot_->world_size(); }
  std::string backend() const override { return "nccl"; }
  bool device_buffers() const override { return true; }

  void barrier() override { boot_->barrier(); }
  void all_reduce_sum(float* data, size_t count) override { all_reduce_sum_async(data, count)->wait(); }
  void all_reduce_sum(double* data, size_t count) override { boot_->all_reduce_sum(data, count); }

  std::unique_ptr<CommWork> all_reduce_sum_async(float* device_data, size_t count) override {
    struct Work final : CommWork {
      NcclCommunicator* self;
      cudaEvent_t start = nullptr, end = nullptr;
      Clock::time_point t0;
      void wait() override {
        if (!end) return;
        self->wait_event(end, "all_reduce_sum(f32)", t0);
        float ms = 0;
        if (cudaEventElapsedTime(&ms, start, end) == cudaSuccess) self->busy_s_ += ms / 1e3;
        cudaEventDestroy(start);
        cudaEventDestroy(end);
        end = nullptr;
      }
    };
    auto w = std::make_unique<Work>();
    w->self = this;
    w->t0 = Clock::now();
    check_cuda(cudaEventCreate(&w->start), "cudaEventCreate");
    check_cuda(cudaEventCreate(&w->end), "cudaEventCreate");
    after_engine_work();
    check_cuda(cudaEventRecord(w->start, stream_), "cudaEventRecord");
    check_nccl(ncclAllReduce(device_data, device_data, count, ncclFloat32, ncclSum, comm_, stream_), "ncclAllReduce");
    check_cuda(cudaEventRecord(w->end, stream_), "cudaEventRecord");
    collectives_++;
    bytes_ += int64_t(count * sizeof(float));
    return w;
  }

  void broadcast(void* device_data, size_t bytes, int root) override {
    const auto t0 = Clock::now();
    after_engine_work();
    check_nccl(ncclBroadcast(device_data, device_data, bytes, ncclUint8, root, comm_, stream_), "ncclBroadcast");
    cudaEvent_t e;
    check_cuda(cudaEventCreateWithFlags(&e, cudaEventDisableTiming), "cudaEventCreate");
    check_cuda(cudaEventRecord(e, stream_), "cudaEventRecord");
    wait_event(e, "broadcast", t0);
    cudaEventDestroy(e);
  }

  std::vector<std::string> all_gather(const std::string& value) override { return boot_->all_gather(value); }

  [[noreturn]] void abort(const std::string& message, int code) override {
    if (comm_) ncclCommAbort(comm_);  // frees peers blocked in NCCL kernels on this communicator
    comm_ = nullptr;
    boot_->abort(message, code);
    std::_Exit(code);  // not reached (the attribute does not travel through the virtual call)
  }

  void finalize() override {
    if (comm_) {
      cudaStreamSynchronize(stream_);
      ncclCommDestroy(comm_);
      comm_ = nullptr;
      cudaStreamDestroy(stream_);
    }
    if (boot_) boot_->finalize();
  }

  CommStats stats() const override { return {busy_s_, collectives_, bytes_}; }

 private:
  void check_cuda(cudaError_t e, const char* what) {
    if (e != cudaSuccess) throw std::runtime_error(std::string("nccl backend: ") + what + ": " + cudaGetErrorString(e));
  }
  void check_nccl(ncclResult_t r, const char* what) {
    if (r != ncclSuccess && r != ncclInProgress) throw std::runtime_error(std::string("nccl backend: ") + what + ": " + ncclGetErrorString(r));
  }

  // The engine queues its kernels (a bucket's copies among them) on the legacy default stream, which
  // a non-blocking stream does not wait for: what is queued on stream_ next starts after them.
  void after_engine_work() {
    cudaEvent_t queued;
    check_cuda(cudaEventCreateWithFlags(&queued, cudaEventDisableTiming), "cudaEventCreate");
    check_cuda(cudaEventRecord(queued, cudaStreamLegacy), "cudaEventRecord");
    check_cuda(cudaStreamWaitEvent(stream_, queued, 0), "cudaStreamWaitEvent");
    cudaEventDestroy(queued);  // the wait keeps the event's state at record time
  }

  // Polls until the communicator is ready, failing on an asynchronous NCCL error or the deadline.
  void wait_comm(const char* what, Clock::time_point t0) {
    for (;;) {
      ncclResult_t state = ncclSuccess;
      ncclCommGetAsyncError(comm_, &state);
      if (state == ncclSuccess) return;
      if (state != ncclInProgress) abort(std::string(what) + ": NCCL error: " + ncclGetErrorString(state), 3);
      if (seconds_since(t0) > timeout_s_) abort(std::string(what) + ": no progress for " + std::to_string(int(timeout_s_)) + " s (a rank died or hangs)", 3);
      std::this_thread::sleep_for(std::chrono::microseconds(100));
    }
  }

  void wait_event(cudaEvent_t e, const char* what, Clock::time_point t0) {
    for (;;) {
      const cudaError_t q = cudaEventQuery(e);
      if (q == cudaSuccess) return;
      if (q != cudaErrorNotReady) abort(std::string(what) + ": CUDA error: " + cudaGetErrorString(q), 3);
      ncclResult_t state = ncclSuccess;
      ncclCommGetAsyncError(comm_, &state);
      if (state != ncclSuccess && state != ncclInProgress) abort(std::string(what) + ": NCCL error: " + ncclGetErrorString(state), 3);
      if (seconds_since(t0) > timeout_s_)
        abort(std::string(what) + ": no progress for " + std::to_string(int(timeout_s_)) + " s (another rank died, hangs, or took a different path)", 3);
      std::this_thread::sleep_for(std::chrono::microseconds(50));
    }
  }

  std::unique_ptr<Communicator> boot_;
  double timeout_s_;
  int device_ = 0;
  ncclComm_t comm_ = nullptr;
  cudaStream_t stream_ = nullptr;
  double busy_s_ = 0;
  int64_t collectives_ = 0, bytes_ = 0;
};

#endif  // VIGT_HAVE_NCCL

}  // namespace

LaunchInfo detect_launch() {
  LaunchInfo l;
  if (has_env("OMPI_COMM_WORLD_SIZE")) {  // mpirun / mpiexec of Open MPI
    l.launcher = "openmpi";
    l.world_size = env_int("OMPI_COMM_WORLD_SIZE", 1);
    l.rank = env_int("OMPI_COMM_WORLD_RANK", 0);
    l.local_rank = env_int("OMPI_COMM_WORLD_LOCAL_RANK", 0);
  } else if (has_env("PMIX_RANK")) {  // srun --mpi=pmix, prterun
    l.launcher = "pmix";
    l.rank = env_int("PMIX_RANK", 0);
    l.world_size = env_int("SLURM_STEP_NUM_TASKS", env_int("SLURM_NTASKS", 0));  // 0: unknown (MPI will tell)
    l.local_rank = env_int("SLURM_LOCALID", 0);
  } else if (has_env("PMI_SIZE")) {  // MPICH's hydra, srun --mpi=pmi2
    l.launcher = "pmi";
    l.world_size = env_int("PMI_SIZE", 1);
    l.rank = env_int("PMI_RANK", 0);
    l.local_rank = env_int("MPI_LOCALRANKID", env_int("SLURM_LOCALID", 0));
  } else if (has_env("SLURM_STEP_NUM_TASKS")) {  // srun without an MPI plugin
    l.launcher = "slurm";
    l.world_size = env_int("SLURM_STEP_NUM_TASKS", 1);
    l.rank = env_int("SLURM_PROCID", 0);
    l.local_rank = env_int("SLURM_LOCALID", 0);
  }
  return l;
}

std::vector<std::string> available_backends() {
  std::vector<std::string> b{"single"};
#ifdef VIGT_HAVE_MPI
  b.push_back("mpi");
#endif
#ifdef VIGT_HAVE_NCCL
  b.push_back("nccl");
#endif
  return b;
}

std::unique_ptr<Communicator> make_communicator(const CommOptions& options) {
  const LaunchInfo launch = detect_launch();
  std::string backend = options.backend;
  const std::string launched = launch.launcher.empty() ? "a plain process"
                                                       : launch.launcher + " with " + std::to_string(launch.world_size) + " rank(s)";
  if (options.timeout_s <= 0) throw std::invalid_argument("--comm-timeout must be > 0 seconds");
  if (launch.launcher == "slurm" && launch.world_size > 1)
    throw std::runtime_error("srun started " + std::to_string(launch.world_size) +
                             " tasks without an MPI plugin, so each would train alone: use `srun --mpi=pmix vigt-train ...` (docs/distributed.md)");
  if (backend == "auto") {
    const bool multi = launch.world_size > 1 || launch.launcher == "pmix";
#ifdef VIGT_HAVE_MPI
    backend = launch.launcher.empty() ? "single" : "mpi";
#else
    if (multi)
      throw std::runtime_error("launched by " + launched + ", but this vigt-train was built without MPI: install libopenmpi-dev and "
                               "reconfigure (CMake finds MPI and defines VIGT_HAVE_MPI), or run a single process");
    backend = "single";
#endif
    (void)multi;
  }
  if (backend == "single") {
    if (launch.world_size > 1)
      throw std::runtime_error("--dist single, but launched by " + launched + ": every rank would train alone on the same output");
    return std::make_unique<SingleCommunicator>();
  }
#ifdef VIGT_HAVE_NCCL
  // One GPU without a launcher: the NCCL path of G ranks with G = 1, bootstrapped without MPI (the
  // unique id needs no exchange), so it runs where no mpirun is installed.
  if (backend == "nccl" && launch.launcher.empty())
    return std::make_unique<NcclCommunicator>(std::make_unique<SingleCommunicator>(), 0, options.timeout_s);
#endif
  if (backend == "mpi" || backend == "nccl") {
#ifdef VIGT_HAVE_MPI
    auto mpi = std::make_unique<MpiCommunicator>(options.timeout_s);
    if (launch.world_size > 0 && mpi->world_size() != launch.world_size)
      throw std::runtime_error("launched by " + launched + " but MPI sees " + std::to_string(mpi->world_size()) +
                               " rank(s): the launcher and the MPI library do not match (srun needs --mpi=pmix or pmi2)");
    if (backend == "mpi") return mpi;
#ifdef VIGT_HAVE_NCCL
    return std::make_unique<NcclCommunicator>(std::move(mpi), launch.local_rank, options.timeout_s);
#else
    throw std::runtime_error("--dist nccl: this vigt-train was built without NCCL (install NCCL and CUDA, reconfigure: VIGT_HAVE_NCCL)");
#endif
#else
    throw std::runtime_error("--dist " + backend + ": this vigt-train was built without MPI (install libopenmpi-dev and reconfigure)");
#endif
  }
  throw std::invalid_argument("--dist " + options.backend + ": unknown backend (auto, single, mpi, nccl)");
}

std::string fingerprint(const void* data, size_t bytes, uint64_t seed) {
  uint64_t h = seed;
  const auto* p = static_cast<const unsigned char*>(data);
  for (size_t i = 0; i < bytes; ++i) {
    h ^= p[i];
    h *= 0x100000001b3ull;
  }
  char out[17];
  std::snprintf(out, sizeof out, "%016llx", (unsigned long long)h);
  return out;
}

std::string fingerprint(const std::string& text) { return fingerprint(text.data(), text.size()); }

void check_same_on_all_ranks(Communicator& comm, const std::vector<std::pair<std::string, std::string>>& named_hashes,
                             const std::string& what) {
  std::string mine;
  for (const auto& [name, hash] : named_hashes) mine += name + "=" + hash + ";";
  const std::vector<std::string> all = comm.all_gather(mine);
  std::string problems;
  for (size_t r = 1; r < all.size(); ++r) {
    if (all[r] == all[0]) continue;
    // Name the differing items (every rank parses the same strings, so all print the same).
    std::string differs;
    for (const auto& [name, hash] : named_hashes) {
      const std::string key = name + "=";
      auto value_in = [&](const std::string& s) {
        const size_t at = s.find(key);
        return at == std::string::npos ? std::string("?") : s.substr(at + key.size(), s.find(';', at) - at - key.size());
      };
      if (value_in(all[r]) != value_in(all[0])) differs += (differs.empty() ? "" : ", ") + name;
    }
    problems += "; rank " + std::to_string(r) + " differs from rank 0 in: " + (differs.empty() ? "(its list of items)" : differs);
  }
  if (!problems.empty())
    throw CollectiveError(what + problems);
}

}  // namespace vigt::apps
