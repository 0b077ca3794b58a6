# Reliability (issue 10, docs/reliability.md). `crash`: vigt-train killed with SIGKILL many times
# and on a full disk; `numerics`: degenerate inputs and extreme learning rates stay finite or fail
# with a clear message.
vigt_test(test_crash SOURCES test_crash.cpp DEPS vigt_apps LABELS crash)
add_dependencies(test_crash vigt-train)
target_compile_definitions(test_crash PRIVATE VIGT_TRAIN_BIN="$<TARGET_FILE:vigt-train>" VIGT_CONFIGS_DIR="${PROJECT_SOURCE_DIR}/configs")
vigt_test(test_numerics SOURCES test_numerics.cpp DEPS vigt_apps LABELS numerics)
add_dependencies(test_numerics vigt-train)
target_compile_definitions(test_numerics PRIVATE VIGT_TRAIN_BIN="$<TARGET_FILE:vigt-train>" VIGT_CONFIGS_DIR="${PROJECT_SOURCE_DIR}/configs")
vigt_test(test_bad_inputs SOURCES test_bad_inputs.cpp DEPS vigt_apps LABELS reliability)
target_compile_definitions(test_bad_inputs PRIVATE VIGT_FUZZ_CORPUS="${PROJECT_SOURCE_DIR}/tests/fuzz/corpus")
vigt_test(test_resume_determinism SOURCES test_resume_determinism.cpp DEPS vigt_apps LABELS crash)
target_compile_definitions(test_resume_determinism PRIVATE VIGT_CONFIGS_DIR="${PROJECT_SOURCE_DIR}/configs")
