#pragma once
// Tensors a module computes from its configuration alone, constant for a key (the sizes, dtype and
// device of a call): made on the first call with that key, then shared by every later one. A forward
// then neither recomputes them nor copies them host -> device, which matters on the GPU: a copy from
// pageable memory waits for the device to finish all queued work first.
//
// A `stamp` makes an entry stale: the image encoder's resampled position embedding passes the weights'
// storage and version, so an optimizer step or a weight load makes it again. Values are made with
// gradients off (a constant is never part of a graph) and returned by value (tensors are handles).
// Thread-safe; a module holds one as a member and calls get() from its const forward.
#include <mutex>
#include <vector>

#include "autograd/grad_mode.h"

namespace vigt::nn {

template <typename Key, typename Value, typename Stamp = int>
class ConstantCache {
 public:
  template <typename Make>
  Value get(const Key& key, Make&& make, const Stamp& stamp = Stamp{}) const {
    std::lock_guard<std::mutex> lock(mutex_);
    for (Entry& e : entries_)
      if (e.key == key) {
        if (!(e.stamp == stamp)) e = {key, stamp, made(make)};
        return e.value;
      }
    entries_.push_back({key, stamp, made(make)});
    return entries_.back().value;
  }

 private:
  struct Entry {
    Key key;
    Stamp stamp;
    Value value;
  };
  template <typename Make>
  static Value made(Make& make) {
    NoGradGuard constant;
    return make();
  }
  mutable std::mutex mutex_;
  mutable std::vector<Entry> entries_;  // a handful: one per image size, level or device seen
};

}  // namespace vigt::nn
