# Rendering and evaluation (issue 6): ray depth, voxels, attention maps, metrics, image / point-cloud
# writers. Depends on the model and the tensor layer, never on data/ (vigt/apps joins the two).
find_package(PkgConfig REQUIRED)
pkg_check_modules(VIGT_EVAL_STB REQUIRED IMPORTED_TARGET stb)
find_package(nanoflann REQUIRED)
vigt_layer_library(vigt_eval DIRS . DEPS vigt_vigt vigt_kernels_cpu nanoflann::nanoflann PkgConfig::VIGT_EVAL_STB OpenMP::OpenMP_CXX)
