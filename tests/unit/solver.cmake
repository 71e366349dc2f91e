rt_add_test(test_solver ${CMAKE_CURRENT_LIST_DIR}/test_solver.c)
# The same suite on the portable scalar kernels (the solver and its portable kernels built in, so the library's copies are not linked).
rt_add_test(test_solver_scalar ${CMAKE_CURRENT_LIST_DIR}/test_solver.c ${PROJECT_SOURCE_DIR}/daemon/core/rt_solver.c ${PROJECT_SOURCE_DIR}/daemon/core/rt_kernels_scalar.c ${PROJECT_SOURCE_DIR}/daemon/core/rt_solver_kernels.c)
target_compile_definitions(test_solver_scalar PRIVATE RT_SOLVER_SCALAR)
