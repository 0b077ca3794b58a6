# vigt-report: its pieces (report), and the page of a real run in headless Chromium (report_page).
vigt_test(test_report SOURCES test_report.cpp DEPS vigt_apps LABELS report)

# The page test needs a run folder: the fixture makes one with vigt-train, vigt-eval, vigt-render
# and vigt-report (about a minute on 2 cores).
set(report_run ${CMAKE_CURRENT_BINARY_DIR}/report_run)
add_executable(test_report_page test_report_page.cpp $<TARGET_OBJECTS:vigt_test_main>)
target_link_libraries(test_report_page PRIVATE vigt_apps doctest::doctest)
target_compile_definitions(test_report_page PRIVATE VIGT_REPORT_RUN_DIR="${report_run}")
vigt_target_warnings(test_report_page)
add_dependencies(test_report_page vigt-train vigt-eval vigt-render vigt-report)
doctest_discover_tests(test_report_page PROPERTIES LABELS report FIXTURES_REQUIRED vigt_report_run)
add_test(NAME report/make_run
         COMMAND ${CMAKE_COMMAND} -DTRAIN=$<TARGET_FILE:vigt-train> -DEVAL=$<TARGET_FILE:vigt-eval> -DRENDER=$<TARGET_FILE:vigt-render>
                 -DREPORT=$<TARGET_FILE:vigt-report> -DCONFIG=${PROJECT_SOURCE_DIR}/configs/micro.json -DOUT=${report_run}
                 -P ${CMAKE_CURRENT_SOURCE_DIR}/make_run.cmake)
set_tests_properties(report/make_run PROPERTIES FIXTURES_SETUP vigt_report_run LABELS report)
