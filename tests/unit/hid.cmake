# The HID sensor report format (proto/rt_hid.c): descriptor, pack and parse
# of every report, rejection rules, fuzzed reports.
rt_add_test(test_hid ${CMAKE_CURRENT_LIST_DIR}/test_hid.c)
target_link_libraries(test_hid PRIVATE rthid)
