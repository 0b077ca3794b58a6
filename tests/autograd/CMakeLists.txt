vigt_test(test_autograd SOURCES test_engine.cpp DEPS vigt_autograd LABELS autograd)
