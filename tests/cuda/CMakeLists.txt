# Runtime, device tensors, autograd on the device; built in every configuration (a build without
# nvcc links kernels/cuda/stub) so that CI shows each case skipping with a message.
vigt_test(test_cuda SOURCES test_cuda_runtime.cpp test_cuda_tensor.cpp DEPS vigt_autograd vigt_kernels_cuda LABELS cuda)
# Large-size CUDA-vs-CPU parity through the op harness's comparison (tests/ops/op_harness.cpp).
vigt_test(test_cuda_ops SOURCES test_cuda_ops_large.cpp ${VIGT_TESTS_DIR}/ops/op_harness.cpp DEPS vigt_autograd LABELS cuda)
# The fused attention (kernels/cuda/attention.h, a plain C++ header: built everywhere, skipping without a GPU).
vigt_test(test_cuda_attention SOURCES test_cuda_attention.cpp DEPS vigt_autograd vigt_kernels_cuda LABELS cuda)
# BF16 autocast (autograd/autocast.h) against its definition in f64; the CPU half runs everywhere.
vigt_test(test_cuda_autocast SOURCES test_cuda_autocast.cpp DEPS vigt_autograd vigt_kernels_cuda LABELS cuda)
# The same kernels' source run on the CPU under an emulation of the CUDA features they use
# (tests/cuda/emulate): their logic is checked where no GPU exists. Needs the CUDA headers (cuda_bf16.h).
if(VIGT_HAVE_CUDA)
  find_package(Python3 COMPONENTS Interpreter)
  find_package(Threads REQUIRED)
  if(Python3_FOUND)
    set(emu_gen ${CMAKE_CURRENT_BINARY_DIR}/attention_emulated)
    set(emu_kdir ${PROJECT_SOURCE_DIR}/kernels/cuda)
    add_custom_command(
      OUTPUT ${emu_gen}/attention.cpp ${emu_gen}/attention_mma.cpp ${emu_gen}/attention.h ${emu_gen}/attention_internal.cuh
      COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/emulate/transform.py ${emu_kdir} ${emu_gen}
      DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/emulate/transform.py ${emu_kdir}/attention.cu ${emu_kdir}/attention_mma.cu
              ${emu_kdir}/attention.h ${emu_kdir}/attention_internal.cuh
      COMMENT "kernels/cuda/attention* -> host emulation sources")
    vigt_test(test_cuda_attention_emulated SOURCES test_cuda_attention_emulated.cpp ${emu_gen}/attention.cpp ${emu_gen}/attention_mma.cpp
              DEPS vigt_autograd Threads::Threads LABELS cuda_emulated)
    target_include_directories(test_cuda_attention_emulated PRIVATE ${emu_gen} ${CUDAToolkit_INCLUDE_DIRS})
    # #pragma unroll; and no fortified longjmp: the emulation switches between fiber stacks with _longjmp.
    target_compile_options(test_cuda_attention_emulated PRIVATE -Wno-unknown-pragmas -U_FORTIFY_SOURCE -D_FORTIFY_SOURCE=0)
  endif()
endif()
# The GEMM test needs the CUDA headers, so only a CUDA build has it (kernels/cuda/gemm.h).
if(VIGT_HAVE_CUDA)
  vigt_test(test_cuda_gemm SOURCES test_cuda_gemm.cpp DEPS vigt_kernels_cuda LABELS cuda)
endif()
# The whole model on the GPU against the CPU (vigt-train/vigt-infer --device cuda); skips without a GPU.
vigt_test(test_cuda_model SOURCES test_cuda_model.cpp DEPS vigt_apps LABELS cuda)
target_compile_definitions(test_cuda_model PRIVATE VIGT_CONFIGS_DIR="${PROJECT_SOURCE_DIR}/configs")
