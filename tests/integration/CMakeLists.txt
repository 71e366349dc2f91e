# Integration tests: a real retargetd on loopback, started and stopped by
# each test on a free port with a temporary control socket. The C tests
# speak the protocol with rtw_* directly (rdt.c); the shell tests drive
# the command-line clients when they are built.
add_library(rdt STATIC rdt.c)
target_link_libraries(rdt PUBLIC retarget rtwire m)

function(rd_add_itest name)
  add_executable(${name} ${name}.c)
  target_link_libraries(${name} PRIVATE rdt)
  add_test(NAME ${name}
    COMMAND ${name} $<TARGET_FILE:retargetd> ${CMAKE_SOURCE_DIR}/tests/data
            $<TARGET_FILE:retargetctl>)
  set_tests_properties(${name} PROPERTIES TIMEOUT 120 SKIP_RETURN_CODE 77)
endfunction()

# the daemon's modules without sockets
add_executable(test_units test_units.c)
target_link_libraries(test_units PRIVATE rdt retargetd-modules)
add_test(NAME test_units COMMAND test_units)

# streams fed from inside the daemon (rd_stream_local: sensor devices), a
# daemon initialised and driven in-process
add_executable(test_local test_local.c)
target_link_libraries(test_local PRIVATE rdt retargetd-modules)
add_test(NAME test_local COMMAND test_local ${CMAKE_SOURCE_DIR}/tests/data)
set_tests_properties(test_local PROPERTIES TIMEOUT 60)

rd_add_itest(test_e2e_wire)
rd_add_itest(test_faults_wire)
rd_add_itest(test_dist_wire)

# The command-line clients end to end (test_cli.sh), with rdt-tool for the
# comparisons, the fault proxy and the flood.
add_executable(rdt-tool rdt_tool.c)
target_link_libraries(rdt-tool PRIVATE retarget rtwire m)
if(TARGET retarget-send AND TARGET retarget-sub AND TARGET retarget-tool)
  add_test(NAME retargetd_cli
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_cli.sh
            $<TARGET_FILE:retargetd> $<TARGET_FILE:retargetctl> $<TARGET_FILE:retarget-send>
            $<TARGET_FILE:retarget-sub> $<TARGET_FILE:retarget-tool> $<TARGET_FILE:rdt-tool>
            ${CMAKE_SOURCE_DIR}/tests/data)
  set_tests_properties(retargetd_cli PROPERTIES TIMEOUT 180)
  # distance streams (retarget-send --distances) end to end
  add_test(NAME retargetd_dist_cli
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_dist_cli.sh
            $<TARGET_FILE:retargetd> $<TARGET_FILE:retargetctl> $<TARGET_FILE:retarget-send>
            $<TARGET_FILE:retarget-sub> $<TARGET_FILE:rdt-tool> ${CMAKE_SOURCE_DIR}/tests/data)
  set_tests_properties(retargetd_dist_cli PROPERTIES TIMEOUT 180)
  # an avatar target: served, and a bad one refused at start and on SIGHUP
  add_test(NAME retargetd_avatar_cli
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_avatar_daemon.sh
            $<TARGET_FILE:retargetd> $<TARGET_FILE:retargetctl> $<TARGET_FILE:retarget-send>
            $<TARGET_FILE:retarget-sub> $<TARGET_FILE:retarget-tool> $<TARGET_FILE:rdt-tool>
            ${CMAKE_SOURCE_DIR}/tests/data)
  set_tests_properties(retargetd_avatar_cli PROPERTIES TIMEOUT 180)
  # VMC out to liblo's oscdump and to a Perl OSC decoder (Protocol::OSC)
  add_test(NAME retargetd_vmc
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_vmc.sh
            $<TARGET_FILE:retargetd> $<TARGET_FILE:retargetctl> $<TARGET_FILE:retarget-send>
            $<TARGET_FILE:retarget-sub> $<TARGET_FILE:retarget-tool> $<TARGET_FILE:rdt-tool>
            ${CMAKE_SOURCE_DIR}/tests/data)
  set_tests_properties(retargetd_vmc PROPERTIES TIMEOUT 180)
endif()

# No allocation per frame: the daemon under a malloc-counting LD_PRELOAD
# shim (not with the sanitizers, which must be the first to interpose).
if(NOT RT_SANITIZE)
  add_library(rdt_alloc_preload SHARED alloc_preload.c)
  target_link_libraries(rdt_alloc_preload PRIVATE dl)
  add_executable(test_noalloc test_noalloc.c)
  target_link_libraries(test_noalloc PRIVATE rdt)
  add_test(NAME test_noalloc
    COMMAND test_noalloc $<TARGET_FILE:retargetd> ${CMAKE_SOURCE_DIR}/tests/data
            $<TARGET_FILE:retargetctl> $<TARGET_FILE:rdt_alloc_preload>)
  set_tests_properties(test_noalloc PROPERTIES TIMEOUT 60)
endif()
