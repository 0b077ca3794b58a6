# Small programs that build with the project and run in seconds (each is also run by a test).
#   mlp               a 2-layer MLP trained with our autograd
#   gemm_ladder       the GEMM teaching ladder (naive, blocked, packed, SIMD), timed, GFLOP/s
#   attention         attention composed from ops vs. the fused flash-style kernel
#   render_occupancy  a checkpoint's occupancy rendered from a virtual camera
add_executable(mlp mlp.cpp)
target_link_libraries(mlp PRIVATE vigt_autograd)
add_executable(gemm_ladder gemm_ladder.cpp)
target_link_libraries(gemm_ladder PRIVATE vigt_kernels_cpu OpenMP::OpenMP_CXX)
add_executable(attention attention.cpp)
target_link_libraries(attention PRIVATE vigt_autograd)
add_executable(render_occupancy render_occupancy.cpp)
target_link_libraries(render_occupancy PRIVATE vigt_apps)
foreach(example mlp gemm_ladder attention render_occupancy)
  vigt_target_warnings(${example})
endforeach()

if(VIGT_BUILD_TESTS)
  # Small sizes: each runs in a few seconds on 2 cores. Each example checks its own result and
  # exits non-zero when it is wrong (see the comment at the end of each main).
  add_test(NAME examples/mlp COMMAND mlp --steps 300)
  add_test(NAME examples/gemm_ladder COMMAND gemm_ladder --n 160 --reps 3)
  add_test(NAME examples/attention COMMAND attention --b 1 --h 2 --l 192 --d 32 --reps 2)
  # render_occupancy needs a checkpoint: a 2-step micro run made by the setup test.
  set(render_run ${CMAKE_CURRENT_BINARY_DIR}/render_occupancy_run)
  add_test(NAME examples/render_occupancy_checkpoint
           COMMAND ${CMAKE_COMMAND} -E env OMP_NUM_THREADS=2 $<TARGET_FILE:vigt-train> --config ${PROJECT_SOURCE_DIR}/configs/micro.json
                   --data synth:seed=1,scenes=4 --steps 2 --seed 1 --quiet --out ${render_run})
  set_tests_properties(examples/render_occupancy_checkpoint PROPERTIES FIXTURES_SETUP render_occupancy_ckpt)
  add_test(NAME examples/render_occupancy
           COMMAND render_occupancy --weights ${render_run} --data synth:seed=1,scenes=4 --size 48
                   --out ${render_run}/occupancy.png --truth ${render_run}/truth.png)
  # The truth render of a synthetic scene from above must show the ground: a lit image.
  set_tests_properties(examples/render_occupancy PROPERTIES FIXTURES_REQUIRED render_occupancy_ckpt
                       PASS_REGULAR_EXPRESSION "ground truth from the same camera: ([1-9][0-9]|100)\\.[0-9]% of pixels lit")
  set_tests_properties(examples/mlp examples/gemm_ladder examples/attention examples/render_occupancy_checkpoint
                       examples/render_occupancy PROPERTIES LABELS examples)
endif()
