# Fuzz targets for every reader of outside data (docs/reliability.md). Each fuzz_<reader>.cpp
# defines LLVMFuzzerTestOneInput and is built twice:
#   fuzz_<reader>         libFuzzer executable, only with clang and -DVIGT_FUZZ=ON
#   fuzz_replay_<reader>  the same target behind replay_main.cpp (any compiler): the CTest test
#                         fuzz/replay/<reader> feeds it every file of corpus/<reader>/, so each
#                         seed and each input that once broke a reader stays a regression test.
set(fuzz_readers safetensors lidar calib image occ3d config)
set(fuzz_deps_safetensors vigt_tensor)
set(fuzz_deps_lidar vigt_data)
set(fuzz_deps_calib vigt_data)
set(fuzz_deps_image vigt_data)
# zlib only to deflate the .npy payloads the target zips itself (fuzz_occ3d.cpp).
find_package(ZLIB REQUIRED)
set(fuzz_deps_occ3d vigt_data ZLIB::ZLIB)
# The config readers alone, not the model library they live in (they need only nlohmann_json).
set(fuzz_sources_config ${PROJECT_SOURCE_DIR}/vigt/config.cpp ${PROJECT_SOURCE_DIR}/vigt/apps/train_config.cpp)
set(fuzz_deps_config vigt_tensor nlohmann_json::nlohmann_json)

foreach(reader IN LISTS fuzz_readers)
  set(sources fuzz_${reader}.cpp ${fuzz_sources_${reader}})
  add_executable(fuzz_replay_${reader} ${sources} replay_main.cpp)
  set(targets fuzz_replay_${reader})
  if(VIGT_FUZZ)
    add_executable(fuzz_${reader} ${sources})
    target_link_options(fuzz_${reader} PRIVATE -fsanitize=fuzzer)
    list(APPEND targets fuzz_${reader})
  endif()
  foreach(t IN LISTS targets)
    target_link_libraries(${t} PRIVATE ${fuzz_deps_${reader}})
    target_include_directories(${t} PRIVATE ${VIGT_TESTS_DIR} ${PROJECT_SOURCE_DIR})
    vigt_target_warnings(${t})
  endforeach()
  add_test(NAME fuzz/replay/${reader} COMMAND fuzz_replay_${reader} ${CMAKE_CURRENT_SOURCE_DIR}/corpus/${reader})
  set_tests_properties(fuzz/replay/${reader} PROPERTIES LABELS fuzz)
endforeach()
