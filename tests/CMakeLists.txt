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
# No include circles among our own headers and sources (daemon, proto,
# clients, bench, tests), and the check's own self-test on constructed ones.
find_program(RT_PYTHON3 python3 REQUIRED)
add_test(NAME include_circles
  COMMAND ${RT_PYTHON3} ${PROJECT_SOURCE_DIR}/scripts/check-include-cycles --root ${PROJECT_SOURCE_DIR}
          daemon proto clients bench tests)
add_test(NAME include_circles_selftest
  COMMAND ${RT_PYTHON3} ${PROJECT_SOURCE_DIR}/scripts/check-include-cycles --self-test)
# The retarget command onto VRM avatars (BVH and VRMA out, --print-map, bad avatars).
add_test(NAME retarget_avatar_cli
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/cli/test_retarget_avatar.sh $<TARGET_FILE:retarget-tool> ${RT_TEST_DATA} ${RT_SHARED_MOCAP})
# Blender imports the avatar BVH and VRMA (skips, 77, without blender).
add_test(NAME retarget_avatar_blender
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/cli/test_blender_avatar.sh $<TARGET_FILE:retarget-tool> ${RT_TEST_DATA})
set_tests_properties(retarget_avatar_blender PROPERTIES SKIP_RETURN_CODE 77)
add_subdirectory(integration)
add_subdirectory(system)
# Real kernel devices in a QEMU guest (uhid, USB gadgets): tests/vm/vm-run.sh.
add_subdirectory(vm)
