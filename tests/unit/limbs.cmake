rt_add_test(test_limbs ${CMAKE_CURRENT_LIST_DIR}/test_limbs.c)
