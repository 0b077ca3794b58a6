vigt_test(test_synth
  SOURCES test_scene.cpp test_geometry.cpp test_occupancy.cpp test_writer.cpp
  DEPS vigt_synth
  LABELS data)
# The CLI test runs the real executable.
add_dependencies(test_synth vigt-synth)
target_compile_definitions(test_synth PRIVATE VIGT_SYNTH_EXE="$<TARGET_FILE:vigt-synth>")
