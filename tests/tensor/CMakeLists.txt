vigt_test(test_tensor SOURCES test_tensor.cpp test_random.cpp test_allocator.cpp DEPS vigt_tensor)
