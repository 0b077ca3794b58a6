vigt_test(test_data SOURCES test_frame.cpp test_frame_errors.cpp test_preprocess.cpp test_query_sampler.cpp DEPS vigt_data LABELS data)
