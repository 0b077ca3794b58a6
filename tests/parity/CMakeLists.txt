vigt_test(test_parity SOURCES test_parity.cpp DEPS vigt_vigt LABELS parity)
