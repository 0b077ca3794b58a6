vigt_test(test_autograd SOURCES test_engine.cpp DEPS vigt_autograd LABELS autograd)
vigt_test(test_profile SOURCES test_profile.cpp DEPS vigt_autograd LABELS autograd ENVIRONMENT VIGT_PROFILE=shapes)
