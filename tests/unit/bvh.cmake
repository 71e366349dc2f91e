# BVH reader/writer and skeleton / forward-kinematics / rotation-math suites.
rt_add_test(test_bvh ${CMAKE_CURRENT_LIST_DIR}/test_bvh.c)
rt_add_test(test_skeleton ${CMAKE_CURRENT_LIST_DIR}/test_skeleton.c)
# Reader and writer limits (issue 19); --wrap=malloc measures the largest
# allocation a file makes the reader ask for.
rt_add_test(test_bvh_limits ${CMAKE_CURRENT_LIST_DIR}/test_bvh_limits.c)
target_link_options(test_bvh_limits PRIVATE -Wl,--wrap=malloc)
