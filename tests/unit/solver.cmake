rt_add_test(test_solver ${CMAKE_CURRENT_LIST_DIR}/test_solver.c)
# The same suite on the portable scalar kernels (rt_solver.c built in, so the library's copy is not linked).
rt_add_test(test_solver_scalar ${CMAKE_CURRENT_LIST_DIR}/test_solver.c ${PROJECT_SOURCE_DIR}/daemon/core/rt_solver.c)
target_compile_definitions(test_solver_scalar PRIVATE RT_SOLVER_SCALAR)
