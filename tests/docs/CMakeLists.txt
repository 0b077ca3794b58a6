# The teaching docs against the code: derivation links and test names, the tour's citations.
vigt_test(test_docs SOURCES test_docs.cpp LABELS docs)
target_compile_definitions(test_docs PRIVATE VIGT_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
