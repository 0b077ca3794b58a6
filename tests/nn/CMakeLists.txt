vigt_test(test_nn SOURCES test_module.cpp test_optim.cpp test_init.cpp test_constant_cache.cpp DEPS vigt_nn LABELS nn)
