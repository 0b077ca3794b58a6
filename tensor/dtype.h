#pragma once
// Element types and devices. f32/f64 carry the maths; integer types hold indices, labels and
// images; bf16/f16 are storage-only types for the CUDA path and for checkpoints on disk.
#include <cstddef>
#include <cstdint>
#include <stdexcept>
#include <string>

namespace vigt {

enum class DType : uint8_t { f32, f64, i32, i64, u8, bf16, f16 };
enum class Device : uint8_t { cpu, cuda };

constexpr size_t dtype_size(DType t) {
  switch (t) {
    case DType::f32: return 4;
    case DType::f64: return 8;
    case DType::i32: return 4;
    case DType::i64: return 8;
    case DType::u8: return 1;
    case DType::bf16: return 2;
    case DType::f16: return 2;
  }
  return 0;
}

constexpr const char* dtype_name(DType t) {
  switch (t) {
    case DType::f32: return "f32";
    case DType::f64: return "f64";
    case DType::i32: return "i32";
    case DType::i64: return "i64";
    case DType::u8: return "u8";
    case DType::bf16: return "bf16";
    case DType::f16: return "f16";
  }
  return "?";
}

constexpr const char* device_name(Device d) { return d == Device::cpu ? "cpu" : "cuda"; }

constexpr bool is_floating(DType t) { return t == DType::f32 || t == DType::f64 || t == DType::bf16 || t == DType::f16; }

// C++ type -> DType, for the typed accessors (data<float>() checks the tensor is f32).
template <typename T> struct dtype_of;
template <> struct dtype_of<float> { static constexpr DType value = DType::f32; };
template <> struct dtype_of<double> { static constexpr DType value = DType::f64; };
template <> struct dtype_of<int32_t> { static constexpr DType value = DType::i32; };
template <> struct dtype_of<int64_t> { static constexpr DType value = DType::i64; };
template <> struct dtype_of<uint8_t> { static constexpr DType value = DType::u8; };

// Runs `body` with `scalar_t` bound to float or double; every compute kernel is written once
// as a template and instantiated through this switch.
#define VIGT_DISPATCH_FLOATING(dtype, op_name, ...)                                              \
  [&] {                                                                                          \
    switch (dtype) {                                                                             \
      case ::vigt::DType::f32: { using scalar_t = float; return __VA_ARGS__(); }                 \
      case ::vigt::DType::f64: { using scalar_t = double; return __VA_ARGS__(); }                \
      default:                                                                                   \
        throw std::invalid_argument(std::string(op_name) + ": expected f32 or f64, got " +       \
                                    ::vigt::dtype_name(dtype));                                  \
    }                                                                                            \
  }()

// Every dtype that has a C++ arithmetic type (all but bf16/f16).
#define VIGT_DISPATCH_ALL(dtype, op_name, ...)                                                   \
  [&] {                                                                                          \
    switch (dtype) {                                                                             \
      case ::vigt::DType::f32: { using scalar_t = float; return __VA_ARGS__(); }                 \
      case ::vigt::DType::f64: { using scalar_t = double; return __VA_ARGS__(); }                \
      case ::vigt::DType::i32: { using scalar_t = int32_t; return __VA_ARGS__(); }               \
      case ::vigt::DType::i64: { using scalar_t = int64_t; return __VA_ARGS__(); }               \
      case ::vigt::DType::u8: { using scalar_t = uint8_t; return __VA_ARGS__(); }                \
      default:                                                                                   \
        throw std::invalid_argument(std::string(op_name) + ": unsupported dtype " +              \
                                    ::vigt::dtype_name(dtype));                                  \
    }                                                                                            \
  }()

}  // namespace vigt
