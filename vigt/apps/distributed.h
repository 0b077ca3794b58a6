#pragma once
// Communicators for data-parallel training: rank, world size, barrier, all-reduce (sum), broadcast,
// all-gather of strings. Three implementations behind one interface:
//   single - one process, every collective the identity (what a plain `vigt-train` gets);
//   mpi    - one process per rank, launched by mpirun / srun (build feature VIGT_HAVE_MPI);
//   nccl   - one process per GPU, bootstrapped over MPI (build feature VIGT_HAVE_NCCL; its
//            all_reduce_sum / broadcast take device memory).
// This header does not depend on the build features: a build without MPI still compiles every
// caller, and make_communicator says clearly when a launch needs a backend that was not built.
//
// Every collective has a deadline (CommOptions::timeout_s): a rank that died, hangs or took
// another code path would otherwise block the others forever; instead the job ends with a message
// naming the collective, the rank and the wait.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace vigt::apps {

// A collective started without waiting (all_reduce_sum_async). wait() returns once the result is
// in the buffer, or ends the job at the communicator's deadline.
class CommWork {
 public:
  virtual ~CommWork() = default;
  virtual void wait() = 0;
};

// Cumulative counters of one rank's communication (for the per-rank timing the trainer prints).
struct CommStats {
  double busy_s = 0;      // time collectives were in flight (overlapped with compute or not)
  int64_t collectives = 0;
  int64_t bytes = 0;      // payload bytes this rank contributed to all-reduces
};

class Communicator {
 public:
  virtual ~Communicator() = default;
  virtual int rank() const = 0;
  virtual int world_size() const = 0;
  virtual std::string backend() const = 0;  // "single", "mpi", "nccl"
  // True when all_reduce_sum / broadcast take device (GPU) memory rather than host memory.
  virtual bool device_buffers() const { return false; }

  virtual void barrier() = 0;
  // In place: every rank ends with the element-wise sum over ranks. Ranks must call collectives
  // in the same order with the same counts (MPI's rule; the trainer's buckets guarantee it).
  virtual void all_reduce_sum(float* data, size_t count) = 0;
  virtual void all_reduce_sum(double* data, size_t count) = 0;  // host memory, small control data
  // Starts an all-reduce of `data` (which must stay alive and untouched until wait()).
  virtual std::unique_ptr<CommWork> all_reduce_sum_async(float* data, size_t count) = 0;
  virtual void broadcast(void* data, size_t bytes, int root) = 0;
  // Every rank's string, in rank order (host memory; for hashes and small messages).
  virtual std::vector<std::string> all_gather(const std::string& value) = 0;

  // Prints "vigt-train: rank R of W: <message>" and ends the whole job (every rank) with `code`;
  // for errors only some ranks see (the others would otherwise wait at their next collective).
  [[noreturn]] virtual void abort(const std::string& message, int code) = 0;
  // Clean shutdown, on every rank, after the last collective (MPI_Finalize); also run by the
  // destructor. Not for error paths: there, abort().
  virtual void finalize() {}

  virtual CommStats stats() const = 0;
};

struct CommOptions {
  std::string backend = "auto";  // auto | single | mpi | nccl
  double timeout_s = 600;        // per collective: longer than any step's imbalance (validation, checkpoints)
};

// The launch environment: what mpirun / srun told this process (before any MPI call).
struct LaunchInfo {
  int rank = 0, world_size = 1, local_rank = 0;
  std::string launcher;  // "" (plain process), "openmpi", "pmi", "pmix", "slurm"
};
LaunchInfo detect_launch();

// "auto": mpi when launched by mpirun/srun with more than one rank (or one rank under a launcher),
// single otherwise. Throws naming the backend and the launch when it cannot be had (a build
// without MPI started by mpirun, nccl without its build feature, srun without a PMI plugin).
std::unique_ptr<Communicator> make_communicator(const CommOptions& options);

// The backends this binary was built with ("single", then "mpi" and "nccl" when present).
std::vector<std::string> available_backends();

// FNV-1a over bytes, as 16 hex digits (config and weight fingerprints exchanged at start).
std::string fingerprint(const void* data, size_t bytes, uint64_t seed = 0xcbf29ce484222325ull);
std::string fingerprint(const std::string& text);

// An error every rank raises at the same point with the same message (so no rank is left waiting
// in a collective): the ranks can report it and shut down cleanly instead of aborting the job.
class CollectiveError : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

// Exchanges named fingerprints ({"config", h}, {"weights", h}, ...) and throws CollectiveError, with
// the same message on every rank, when any rank's differ from rank 0's: "<what>: rank 1 differs
// from rank 0 in: config".
void check_same_on_all_ranks(Communicator& comm, const std::vector<std::pair<std::string, std::string>>& named_hashes,
                             const std::string& what = "the ranks were not started alike");

}  // namespace vigt::apps
