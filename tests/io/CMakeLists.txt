vigt_test(test_io SOURCES test_safetensors.cpp DEPS vigt_tensor LABELS io)
