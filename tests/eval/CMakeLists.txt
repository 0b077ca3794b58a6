# Rendering and evaluation tests. `metrics`: the oracle and hand-computed metric checks (issue 6
# acceptance); `eval`: renderer details, fast path, outputs, the Occ3D reader, the CLIs.
find_package(ZLIB REQUIRED)  # only to write a numpy-style deflated labels.npz for the reader test
vigt_test(test_eval_metrics SOURCES test_metrics.cpp test_oracle.cpp test_visibility.cpp DEPS vigt_apps LABELS metrics)
vigt_test(test_eval SOURCES test_render.cpp test_outputs.cpp test_occ3d.cpp test_folded.cpp test_cli.cpp
          DEPS vigt_apps ZLIB::ZLIB LABELS eval)
add_dependencies(test_eval vigt-eval vigt-render vigt-train)
target_compile_definitions(test_eval PRIVATE VIGT_EVAL_BIN="$<TARGET_FILE:vigt-eval>" VIGT_RENDER_BIN="$<TARGET_FILE:vigt-render>"
                           VIGT_TRAIN_BIN="$<TARGET_FILE:vigt-train>" VIGT_CONFIGS_DIR="${PROJECT_SOURCE_DIR}/configs")
