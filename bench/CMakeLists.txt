# retarget-bench: per-frame solver speed at equal accuracy, ours against the
# solvers people would use instead. The peers (liblbfgs, Ceres) are optional
# and linked into this benchmark only: the library and the daemon never see
# them.
add_executable(retarget-bench retarget_bench.c problems.c solvers.c alloc_count.c)
target_link_libraries(retarget-bench PRIVATE retarget)
target_compile_definitions(retarget-bench PRIVATE RT_BENCH_MOCAP="${RT_SHARED_MOCAP}"
  RT_BENCH_BUILD_TYPE="${CMAKE_BUILD_TYPE}")
# Record the retargeter's per-frame problems exactly as its solver gets them
# (bench/problems.c): the library's calls to these two functions go through
# the bench's __wrap_ versions.
target_link_options(retarget-bench PRIVATE
  -Wl,--wrap=rt_solver_solve -Wl,--wrap=rt_solver_set_anchor)

# liblbfgs (Debian: liblbfgs-dev) has no CMake or pkg-config file.
find_path(LBFGS_INCLUDE_DIR lbfgs.h)
find_library(LBFGS_LIBRARY lbfgs)
if(LBFGS_INCLUDE_DIR AND LBFGS_LIBRARY)
  message(STATUS "retarget-bench: liblbfgs found (${LBFGS_LIBRARY})")
  target_include_directories(retarget-bench PRIVATE ${LBFGS_INCLUDE_DIR})
  target_link_libraries(retarget-bench PRIVATE ${LBFGS_LIBRARY})
  target_compile_definitions(retarget-bench PRIVATE RT_BENCH_HAVE_LBFGS=1)
else()
  message(STATUS "retarget-bench: liblbfgs not found (liblbfgs-dev): its solver is skipped")
endif()

# Ceres (Debian: libceres-dev) needs a C++ compiler for the small harness.
include(CheckLanguage)
check_language(CXX)
set(RT_BENCH_CERES OFF)
if(CMAKE_CXX_COMPILER)
  enable_language(CXX)
  find_package(Ceres QUIET)
  if(Ceres_FOUND)
    set(RT_BENCH_CERES ON)
  endif()
endif()
if(RT_BENCH_CERES)
  message(STATUS "retarget-bench: Ceres ${Ceres_VERSION} found")
  target_sources(retarget-bench PRIVATE ceres_harness.cc)
  set_target_properties(retarget-bench PROPERTIES CXX_STANDARD 17 CXX_STANDARD_REQUIRED ON CXX_EXTENSIONS OFF)
  target_link_libraries(retarget-bench PRIVATE Ceres::ceres)
  target_compile_definitions(retarget-bench PRIVATE RT_BENCH_HAVE_CERES=1)
else()
  message(STATUS "retarget-bench: Ceres not found (libceres-dev, and a C++ compiler): its solvers are skipped")
endif()

# Smoke test: a few frames of the bundled CMU take, JSON checked with
# python3 -m json.tool.
add_test(NAME bench_smoke
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/smoke.sh $<TARGET_FILE:retarget-bench>
          ${CMAKE_SOURCE_DIR}/tests/data/cmu-mb_13_29-short.bvh)
set_tests_properties(bench_smoke PROPERTIES TIMEOUT 60)

# proportion-grid: the retargeter on bodies of other proportions (legs, arms,
# torso; random ones), wrong-way elbows and knees, pops, jitter, contacts.
add_executable(proportion-grid proportion_grid.c)
target_link_libraries(proportion-grid PRIVATE retarget)
target_compile_definitions(proportion-grid PRIVATE RT_BENCH_MOCAP="${RT_SHARED_MOCAP}"
  RT_BENCH_FIXTURES="${CMAKE_SOURCE_DIR}/tests/data")

# The proportion grid's fast subset (the bundled fixtures; legs x0.6, x0.7,
# x1.3, x1.4, arms x0.7, x1.5, torso x0.8, x1.3, short legs with short arms):
# no elbow or knee bent the wrong way, no pop, exact bones. And the property
# test: random proportions (each leg, arm and the torso its own factor in the
# grid's ranges; fixed seeds) never fold a hinge or pop.
add_test(NAME proportion_grid_fast
  COMMAND proportion-grid --check --quiet --goals wrong,pops,bones --cells 0,1,6,7,8,15,16,20,21
          ${CMAKE_SOURCE_DIR}/tests/data/cmu-mb_13_29-short.bvh
          ${CMAKE_SOURCE_DIR}/tests/data/cmu-3dsmax_131_01-short.bvh
          ${CMAKE_SOURCE_DIR}/tests/data/cmu-daz-scaled_60_01-short.bvh)
add_test(NAME proportion_property
  COMMAND proportion-grid --check --quiet --goals wrong,pops,bones --random 12 --seed 2026
          ${CMAKE_SOURCE_DIR}/tests/data/cmu-mb_13_29-short.bvh
          ${CMAKE_SOURCE_DIR}/tests/data/cmu-3dsmax_131_01-short.bvh
          ${CMAKE_SOURCE_DIR}/tests/data/cmu-daz-scaled_60_01-short.bvh)
# And where the fixtures meet them (legs x0.7, x1.3, arms x1.5, torso x0.8,
# x1.3): jitter <= 1.1x rotation transfer's (measured at most 1.086, daz
# 60_01 legs x1.3) and, where rotation transfer breaks contacts, close-pair
# error <= 1/3 of its own (at most 0.29, 131_01 legs x0.7). No deadline, so
# the figures do not depend on the machine's load.
add_test(NAME proportion_grid_fast_quality
  COMMAND proportion-grid --check --quiet --goals jitter,contacts --cells 1,6,15,16,20
          ${CMAKE_SOURCE_DIR}/tests/data/cmu-mb_13_29-short.bvh
          ${CMAKE_SOURCE_DIR}/tests/data/cmu-3dsmax_131_01-short.bvh
          ${CMAKE_SOURCE_DIR}/tests/data/cmu-daz-scaled_60_01-short.bvh)
set_tests_properties(proportion_grid_fast proportion_property proportion_grid_fast_quality
  PROPERTIES TIMEOUT 300)
