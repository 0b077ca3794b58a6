vigt_layer_library(vigt_nn DIRS . DEPS vigt_autograd)
