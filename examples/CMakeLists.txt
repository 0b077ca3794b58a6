# Small programs that build with the project and run in seconds (each is also run by a test).
add_executable(mlp mlp.cpp)
target_link_libraries(mlp PRIVATE vigt_autograd)
vigt_target_warnings(mlp)
if(VIGT_BUILD_TESTS)
  add_test(NAME examples/mlp COMMAND mlp --steps 300)
  set_tests_properties(examples/mlp PROPERTIES LABELS examples)
endif()
