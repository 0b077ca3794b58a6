#pragma once
// A tensor saved for backward, with the version of its storage at the time it was saved.
//
// If someone writes into the tensor (or any view of its storage) in place before backward runs,
// the gradient would be computed from the wrong values - silently. unpack() catches that and names
// the op, the way PyTorch does (pytorch PR #18523).
#include <stdexcept>
#include <string>

#include "tensor/tensor.h"

namespace vigt::autograd {

class SavedTensor {
 public:
  SavedTensor() = default;
  // Saves a history-free alias: saving the output of the node itself must not make a reference
  // cycle (output -> node -> output).
  explicit SavedTensor(const Tensor& t) : data_(t.defined() ? t.detach() : Tensor()), version_(t.defined() ? t.version() : 0) {}

  const Tensor& unpack(const std::string& op) const {
    if (!data_.defined()) throw std::logic_error(op + ": saved tensor was released (backward through the graph a second time? pass retain_graph=true)");
    if (data_.version() != version_)
      throw std::runtime_error("one of the tensors needed for gradient computation has been modified by an in-place operation: a " +
                               shape_str(data_.shape()) + " " + dtype_name(data_.dtype()) + " tensor saved by " + op +
                               " is at version " + std::to_string(data_.version()) + ", expected version " + std::to_string(version_));
    return data_;
  }
  bool defined() const { return data_.defined(); }
  void reset() { data_ = Tensor(); }

 private:
  Tensor data_;
  uint64_t version_ = 0;
};

}  // namespace vigt::autograd
