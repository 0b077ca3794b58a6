# Every tests/ops/test_*.cpp joins one executable; each VIGT_OP_TEST registers forward, gradcheck
# and noncontiguous CTest tests for its op.
file(GLOB op_test_sources CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/test_*.cpp")
vigt_test(test_ops SOURCES op_harness.cpp ${op_test_sources} DEPS vigt_autograd LABELS ops)
