vigt_layer_library(vigt_tensor DIRS . DEPS OpenMP::OpenMP_CXX nlohmann_json::nlohmann_json)
