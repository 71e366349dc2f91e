# Sensor devices without a device (daemon/inputs/devices/, daemon/base/rd_ring.c): the
# configuration, loading, the lock-free ring, the manager's state machine
# through a fake backend; and the hidraw backend itself (reader threads,
# ring, eventfd, event loop, scans) on an emulated hidapi.
rt_add_test(test_device ${CMAKE_CURRENT_LIST_DIR}/test_device.c)
target_link_libraries(test_device PRIVATE retargetd-modules)
set_tests_properties(test_device PROPERTIES TIMEOUT 120)
rt_add_test(test_device_hid ${CMAKE_CURRENT_LIST_DIR}/test_device_hid.c)
target_link_libraries(test_device_hid PRIVATE retargetd-modules)
set_tests_properties(test_device_hid PROPERTIES TIMEOUT 60)
