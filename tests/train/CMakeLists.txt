vigt_test(test_train SOURCES test_train.cpp test_loader.cpp DEPS vigt_apps LABELS train)
add_dependencies(test_train vigt-train)
target_compile_definitions(test_train PRIVATE VIGT_TRAIN_BIN="$<TARGET_FILE:vigt-train>" VIGT_CONFIGS_DIR="${PROJECT_SOURCE_DIR}/configs")
