cmake_minimum_required(VERSION 3.25)
project(retargetd VERSION 0.1.0 LANGUAGES C)

set(CMAKE_C_STANDARD 17)
set(CMAKE_C_STANDARD_REQUIRED ON)
set(CMAKE_C_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE RelWithDebInfo CACHE STRING "Build type" FORCE)
endif()

add_compile_options(-Wall -Wextra -Werror -D_GNU_SOURCE)

option(RT_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
if(RT_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

include(GNUInstallDirs)
enable_testing()

# Where the shared (read-only) motion capture data lives; optional checks and
# benchmarks that read the Bandai files skip when it is absent.
set(RT_SHARED_MOCAP "${CMAKE_SOURCE_DIR}/../shared/mocap" CACHE PATH "Shared mocap folder")

find_package(PkgConfig REQUIRED)

add_subdirectory(daemon/core)
add_subdirectory(proto)
add_subdirectory(daemon)
add_subdirectory(clients)
add_subdirectory(tests)
add_subdirectory(bench)
