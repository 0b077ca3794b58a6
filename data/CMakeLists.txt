# Frame loading (nuScenes-style layout) and image preprocessing. Depends on the tensor layer only.
find_package(PkgConfig REQUIRED)
pkg_check_modules(STB REQUIRED IMPORTED_TARGET stb)
# libjpeg-turbo (Debian libjpeg62-turbo-dev): the JPEG decoder PIL uses, for bit-exact official inputs.
find_package(JPEG REQUIRED)
vigt_layer_library(vigt_data DIRS . DEPS vigt_tensor nlohmann_json::nlohmann_json PkgConfig::STB JPEG::JPEG)
# The resize and normalisation must round like PyTorch's float32 kernels: fused multiply-adds
# exactly where aten has them (std::fma in the resize) and nowhere else, so no contraction by the
# compiler (ISO C++ mode already implies it; this keeps it so under any flags).
target_compile_options(vigt_data PRIVATE -ffp-contract=off)
add_subdirectory(synth)
