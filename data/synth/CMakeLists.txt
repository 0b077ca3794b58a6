# Procedural synthetic dataset (domain.md 5): scene grammar, rigs, ray caster, camera renderer,
# LiDAR simulator, Occ3D-style ground truth, .npz and scene writers. Depends on the data layer's
# Frame types and on the tensor layer only.
vigt_layer_library(vigt_synth DIRS . DEPS vigt_data vigt_tensor nlohmann_json::nlohmann_json PkgConfig::STB)

# vigt-synth: the dataset writer / previewer (interface: docs/synthetic-data.md).
find_package(CLI11 REQUIRED)
add_executable(vigt-synth ${CMAKE_CURRENT_SOURCE_DIR}/../cli/vigt_synth.cpp)
target_link_libraries(vigt-synth PRIVATE vigt_synth CLI11::CLI11 Threads::Threads)
vigt_target_warnings(vigt-synth)
target_compile_options(vigt_synth PRIVATE -ffp-contract=off)
