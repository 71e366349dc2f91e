# BVH reader/writer and skeleton / forward-kinematics / rotation-math suites.
rt_add_test(test_bvh ${CMAKE_CURRENT_LIST_DIR}/test_bvh.c)
rt_add_test(test_skeleton ${CMAKE_CURRENT_LIST_DIR}/test_skeleton.c)
