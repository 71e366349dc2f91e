rt_add_test(test_rig ${CMAKE_CURRENT_LIST_DIR}/test_rig.c)
rt_add_test(test_retarget ${CMAKE_CURRENT_LIST_DIR}/test_retarget.c)
rt_add_test(test_quality ${CMAKE_CURRENT_LIST_DIR}/test_quality.c)
rt_add_test(test_distances ${CMAKE_CURRENT_LIST_DIR}/test_distances.c)
