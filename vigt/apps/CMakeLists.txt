# The applications: they join the model (vigt/) and the data (data/), which never see each other.
find_package(CLI11 REQUIRED)
vigt_layer_library(vigt_apps DIRS . DEPS vigt_vigt vigt_eval vigt_data vigt_synth CLI11::CLI11)
# The library globs every .cpp here; the mains are the executables' own.
get_target_property(apps_sources vigt_apps SOURCES)
list(FILTER apps_sources EXCLUDE REGEX "vigt_(train|infer|eval|render)\\.cpp$")
set_target_properties(vigt_apps PROPERTIES SOURCES "${apps_sources}")
foreach(app train infer eval render)
  add_executable(vigt-${app} vigt_${app}.cpp)
  target_link_libraries(vigt-${app} PRIVATE vigt_apps)
  vigt_target_warnings(vigt-${app})
  set_target_properties(vigt-${app} PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
endforeach()
