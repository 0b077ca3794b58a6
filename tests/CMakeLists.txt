find_package(doctest REQUIRED)
include(doctest)
set(VIGT_TESTS_DIR "${CMAKE_CURRENT_SOURCE_DIR}")

# vigt_test(<name> SOURCES ... DEPS ... [LABELS ...]): one doctest executable; every TEST_CASE
# becomes its own CTest test (doctest_discover_tests), so `ctest -R op/add` runs one case.
add_library(vigt_test_main OBJECT doctest_main.cpp)
target_link_libraries(vigt_test_main PUBLIC doctest::doctest)
target_compile_definitions(vigt_test_main PUBLIC VIGT_SHARED_DEFAULT="${VIGT_SHARED_DIR}")

function(vigt_test name)
  cmake_parse_arguments(ARG "" "" "SOURCES;DEPS;LABELS;ENVIRONMENT" ${ARGN})
  add_executable(${name} ${ARG_SOURCES} $<TARGET_OBJECTS:vigt_test_main>)
  target_link_libraries(${name} PRIVATE ${ARG_DEPS} doctest::doctest)
  target_compile_definitions(${name} PRIVATE VIGT_SHARED_DEFAULT="${VIGT_SHARED_DIR}")
  target_include_directories(${name} PRIVATE ${VIGT_TESTS_DIR} ${CMAKE_CURRENT_SOURCE_DIR})
  vigt_target_warnings(${name})
  # Test code is checking code: -O1 compiles it ~1.7x faster than -O3 (the tests were 40 % of CI's
  # build), and the work it checks runs in the optimized libraries.
  target_compile_options(${name} PRIVATE $<$<CONFIG:Release>:-O1>)
  set(props)
  if(ARG_LABELS)
    list(APPEND props LABELS "${ARG_LABELS}")
  endif()
  if(ARG_ENVIRONMENT)  # VAR=value pairs the discovered tests run with
    list(APPEND props ENVIRONMENT "${ARG_ENVIRONMENT}")
  endif()
  if(props)
    list(PREPEND props PROPERTIES)
  endif()
  doctest_discover_tests(${name} ${props})
endfunction()

# Each folder of tests adds its executables; a file tests/<area>/CMakeLists.txt is picked up here.
file(GLOB test_dirs LIST_DIRECTORIES true CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/*")
foreach(dir IN LISTS test_dirs)
  if(IS_DIRECTORY "${dir}" AND EXISTS "${dir}/CMakeLists.txt")
    add_subdirectory("${dir}")
  endif()
endforeach()
