vigt_test(test_nn SOURCES test_module.cpp test_optim.cpp test_init.cpp DEPS vigt_nn LABELS nn)
