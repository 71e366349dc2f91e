# The wire helpers (proto/rt_wire.c): decode and validation, encode, hash,
# splitting and reassembly, fuzzed datagrams.
rt_add_test(test_wire ${CMAKE_CURRENT_LIST_DIR}/test_wire.c)
target_link_libraries(test_wire PRIVATE rtwire)

# libretarget-client against a fake daemon on 127.0.0.1 (real sockets).
rt_add_test(test_client ${CMAKE_CURRENT_LIST_DIR}/test_client.c)
target_link_libraries(test_client PRIVATE rtclient)
set_tests_properties(test_client PROPERTIES TIMEOUT 60)

# The Python example client (clients/python/retarget_sub.py) against the
# daemon; skipped without Debian's python3-protobuf / protobuf-compiler.
if(TARGET retargetd AND TARGET retarget-python)
  add_test(NAME python_client
    COMMAND ${PROJECT_SOURCE_DIR}/clients/python/selftest.sh $<TARGET_FILE:retargetd>
            $<TARGET_FILE:retarget-send> ${PROJECT_BINARY_DIR}/clients/python
            ${RT_TEST_DATA}/cmu-mb_13_29-short.bvh)
  set_tests_properties(python_client PROPERTIES SKIP_RETURN_CODE 77 TIMEOUT 60)
endif()

# retarget-send and retarget-sub as commands (bad input, --timeout, a take
# recorded through the daemon and finished by SIGINT).
if(TARGET retargetd)
  add_test(NAME client_tools
    COMMAND ${PROJECT_SOURCE_DIR}/clients/test_tools.sh $<TARGET_FILE:retargetd>
            $<TARGET_FILE:retarget-send> $<TARGET_FILE:retarget-sub>
            ${RT_TEST_DATA}/cmu-mb_13_29-short.bvh $<TARGET_FILE:retargetctl>)
  set_tests_properties(client_tools PROPERTIES TIMEOUT 240)
  # retarget-sub killed with SIGKILL mid-take, then --recover (issue 19)
  add_test(NAME record_crash
    COMMAND ${PROJECT_SOURCE_DIR}/clients/test_record_crash.sh $<TARGET_FILE:retargetd>
            $<TARGET_FILE:retarget-send> $<TARGET_FILE:retarget-sub> $<TARGET_FILE:retarget-tool>
            ${RT_TEST_DATA}/cmu-mb_13_29-short.bvh)
  set_tests_properties(record_crash PROPERTIES TIMEOUT 300)
endif()

# The wire-format pre-scan in front of protobuf-c (issue 19): the bytes of
# the two protobuf-c findings are refused as "wire".
rt_add_test(test_wire_prescan ${CMAKE_CURRENT_LIST_DIR}/test_wire_prescan.c)
target_link_libraries(test_wire_prescan PRIVATE rtwire)
