vigt_test(test_model SOURCES test_model.cpp DEPS vigt_vigt LABELS model)
target_compile_definitions(test_model PRIVATE VIGT_CONFIGS_DIR="${PROJECT_SOURCE_DIR}/configs")
