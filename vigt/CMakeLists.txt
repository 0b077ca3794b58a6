vigt_layer_library(vigt_vigt DIRS . DEPS vigt_nn nlohmann_json::nlohmann_json)
add_subdirectory(eval)
add_subdirectory(apps)
