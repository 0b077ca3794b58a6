# vigt-train under mpirun (label `distributed`): skipped with a message when the build has no MPI.
get_property(vigt_mpiexec GLOBAL PROPERTY VIGT_MPIEXEC)
vigt_test(test_distributed SOURCES test_distributed.cpp test_grad_hook.cpp DEPS vigt_apps LABELS distributed)
add_dependencies(test_distributed vigt-train)
target_compile_definitions(test_distributed PRIVATE VIGT_TRAIN_BIN="$<TARGET_FILE:vigt-train>" VIGT_CONFIGS_DIR="${PROJECT_SOURCE_DIR}/configs"
                           VIGT_MPIEXEC="${vigt_mpiexec}")
