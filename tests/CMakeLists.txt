find_package(PkgConfig REQUIRED)
pkg_check_modules(CMOCKA REQUIRED IMPORTED_TARGET cmocka)

set(RT_TEST_DATA "${CMAKE_CURRENT_SOURCE_DIR}/data")

# rt_add_test(NAME SOURCES...): a cmocka unit test linked against libretarget.
# The test gets RT_TEST_DATA (bundled CMU fixtures) and RT_SHARED_MOCAP
# (optional; tests that need it skip when it is missing) as compile definitions.
function(rt_add_test name)
  add_executable(${name} ${ARGN})
  target_link_libraries(${name} PRIVATE retarget PkgConfig::CMOCKA)
  target_compile_definitions(${name} PRIVATE
    RT_TEST_DATA="${RT_TEST_DATA}" RT_SHARED_MOCAP="${RT_SHARED_MOCAP}")
  add_test(NAME ${name} COMMAND ${name})
  # label "unit": what tests/valgrind-unit runs under memcheck
  set_tests_properties(${name} PROPERTIES SKIP_RETURN_CODE 77 LABELS unit)
endfunction()

add_subdirectory(unit)

# The retarget command end to end (bad input, atomic output, --stats).
add_test(NAME retarget_cli
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/cli/test_retarget_cli.sh $<TARGET_FILE:retarget-tool> ${RT_TEST_DATA})
add_subdirectory(integration)
add_subdirectory(system)
# Real kernel devices in a QEMU guest (uhid, USB gadgets): tests/vm/vm-run.sh.
add_subdirectory(vm)
