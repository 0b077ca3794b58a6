vigt_layer_library(vigt_kernels_cpu DIRS . DEPS vigt_tensor OpenMP::OpenMP_CXX)

# Per-ISA files get their -m flags; everything else stays baseline x86-64, so one binary runs on any
# x86-64 and the SIMD code is reached only when active_isa() allows it (kernels/cpu/cpu_features.h).
file(GLOB vigt_kernels_cpu_avx512 CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*_avx512.cpp")
file(GLOB vigt_kernels_cpu_avx2 CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*_avx2.cpp")
set_source_files_properties(${vigt_kernels_cpu_avx512} PROPERTIES
  COMPILE_OPTIONS "-mavx512f;-mavx512bw;-mavx512vl;-mavx512dq;-mfma;-mavx2")
set_source_files_properties(${vigt_kernels_cpu_avx2} PROPERTIES COMPILE_OPTIONS "-mavx2;-mfma")
# AdamW must round as PyTorch's unfused kernels do: GCC contracts vector a * b + c into an FMA, also
# from separate intrinsics, unless told not to.
set_property(SOURCE ${CMAKE_CURRENT_SOURCE_DIR}/adamw_avx512.cpp APPEND PROPERTY COMPILE_OPTIONS "-ffp-contract=off")
