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

# Fuzz targets (tests/fuzz, issue 19): a tree of its own, built with clang
# and libFuzzer, that holds only the parsers' libraries and the targets:
#   CC=clang cmake -S . -B build-fuzz -DRT_FUZZ=ON && cmake --build build-fuzz
option(RT_FUZZ "Build only the libFuzzer targets (needs CC=clang)" OFF)
if(RT_FUZZ)
  if(NOT CMAKE_C_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "RT_FUZZ needs clang (CC=clang), not ${CMAKE_C_COMPILER_ID}")
  endif()
  add_compile_options(-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=all
                      -fno-omit-frame-pointer -g
                      # clang notes the AVX-512 helpers of rt_solver.c change the ABI:
                      # they are static and never cross a call boundary
                      -Wno-psabi)
  add_link_options(-fsanitize=address,undefined)
  find_package(PkgConfig REQUIRED)
  add_subdirectory(daemon/core)
  add_subdirectory(proto)
  add_subdirectory(tests/fuzz)
  return()
endif()

# A system service: by default installed under /usr (units, /etc and /lib as
# Debian lays them out; retargetd.service runs /usr/sbin/retargetd) and
# packaged the same way by cpack. -DCMAKE_INSTALL_PREFIX=DIR (or
# cmake --install --prefix DIR) keeps everything under DIR.
if(CMAKE_INSTALL_PREFIX_INITIALIZED_TO_DEFAULT)
  set(CMAKE_INSTALL_PREFIX "/usr" CACHE PATH "Install prefix" FORCE)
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

# ------------------------------------------------------------ installation
# Binaries, libretarget-client (header, .so, .pc) are installed by their
# directories. Here: the systemd units, sysusers.d, the udev rule, the
# default configuration, man pages and documentation, where Debian 12
# expects them. When the prefix is /usr at install time (the default, and
# the package's) the units and the udev rule go to /lib/systemd/system and
# /lib/udev/rules.d (bookworm's layout), sysusers to /usr/lib/sysusers.d and
# the config to /etc/retargetd; with any other prefix
# (cmake --install --prefix DIR) everything stays under DIR (DIR/lib/...,
# DIR/etc/retargetd). DESTDIR= stages either.
set(RD_SRC ${PROJECT_SOURCE_DIR}/systemd)
install(CODE "
  if(CMAKE_INSTALL_PREFIX STREQUAL \"/usr\")
    set(_rd_root \"\")
  else()
    set(_rd_root \"\${CMAKE_INSTALL_PREFIX}\")
  endif()
  file(INSTALL DESTINATION \"\${_rd_root}/lib/systemd/system\" TYPE FILE
       FILES \"${RD_SRC}/retargetd.service\" \"${RD_SRC}/retargetd.socket\")
  file(INSTALL DESTINATION \"\${_rd_root}/lib/udev/rules.d\" TYPE FILE
       FILES \"${RD_SRC}/udev/70-retargetd.rules\")
  file(INSTALL DESTINATION \"\${CMAKE_INSTALL_PREFIX}/lib/sysusers.d\" TYPE FILE
       FILES \"${RD_SRC}/sysusers.d/retargetd.conf\")
  # the commented defaults: what the daemon does without a file
  file(INSTALL DESTINATION \"\${_rd_root}/etc/retargetd\" TYPE FILE
       FILES \"${RD_SRC}/retargetd.conf.example\" RENAME retargetd.conf)
")
install(FILES systemd/retargetd.conf.example proto/PROTOCOL.md proto/HID.md README.md ARCHITECTURE.md
  DESTINATION ${CMAKE_INSTALL_DOCDIR})
# man pages, compressed as Debian ships them (gzip -9n: reproducible)
set(RD_MANPAGES retarget.1 retarget-send.1 retarget-sub.1 retargetctl.1 retargetd.conf.5 retargetd.8)
find_program(GZIP gzip REQUIRED)
set(RD_MAN_GZ)
foreach(m ${RD_MANPAGES})
  add_custom_command(OUTPUT ${CMAKE_BINARY_DIR}/man/${m}.gz
    COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_BINARY_DIR}/man
    COMMAND ${GZIP} -9nc ${PROJECT_SOURCE_DIR}/docs/man/${m} > ${CMAKE_BINARY_DIR}/man/${m}.gz
    DEPENDS ${PROJECT_SOURCE_DIR}/docs/man/${m} VERBATIM)
  list(APPEND RD_MAN_GZ ${CMAKE_BINARY_DIR}/man/${m}.gz)
  string(REGEX REPLACE ".*\\.([0-9])$" "\\1" sect ${m})
  install(FILES ${CMAKE_BINARY_DIR}/man/${m}.gz DESTINATION ${CMAKE_INSTALL_MANDIR}/man${sect})
endforeach()
add_custom_target(manpages ALL DEPENDS ${RD_MAN_GZ})

# ------------------------------------------------------------ Debian package
# cpack -G DEB (in the build directory): retargetd_VERSION_ARCH.deb
set(CPACK_PACKAGE_NAME retargetd)
set(CPACK_PACKAGE_VENDOR "retargetd")
set(CPACK_PACKAGE_CONTACT "retargetd maintainers <retargetd@localhost>")
set(CPACK_PACKAGE_DESCRIPTION_SUMMARY "real-time motion retargeting daemon (normalized EDM)")
set(CPACK_PACKAGE_DESCRIPTION
  "retargetd retargets live motion-capture streams over UDP onto other skeletons\n"
  "with normalized Euclidean distance matrices and publishes the poses to\n"
  "subscribers. Includes the offline retarget tool, retarget-send,\n"
  "retarget-sub, retargetctl and libretarget-client.")
string(REPLACE ";" "" CPACK_PACKAGE_DESCRIPTION "${CPACK_PACKAGE_DESCRIPTION}")
set(CPACK_PACKAGING_INSTALL_PREFIX "/usr")
set(CPACK_DEBIAN_FILE_NAME DEB-DEFAULT)
set(CPACK_DEBIAN_PACKAGE_SECTION net)
set(CPACK_DEBIAN_PACKAGE_PRIORITY optional)
# libjansson4: glTF / VRM avatars (daemon/core/rt_gltf.c)
# libhidapi-hidraw0, libusb-1.0-0, libudev1: the sensor devices (rd_device.c)
# liblo7: the VMC protocol's OSC (outputs/rd_out_vmc.c)
set(CPACK_DEBIAN_PACKAGE_DEPENDS
  "libc6 (>= 2.34), libprotobuf-c1 (>= 1.0.1), libjansson4 (>= 2.13), libsystemd0 (>= 246), libhidapi-hidraw0 (>= 0.10), libusb-1.0-0 (>= 2:1.0.21), libudev1 (>= 183), liblo7 (>= 0.31)")
# the units' ExecReload= is retargetctl (in the package): no procps needed
set(CPACK_DEBIAN_PACKAGE_RECOMMENDS "systemd, udev")
set(CPACK_DEBIAN_PACKAGE_CONTROL_EXTRA
  "${PROJECT_SOURCE_DIR}/systemd/debian/postinst;${PROJECT_SOURCE_DIR}/systemd/debian/prerm;${PROJECT_SOURCE_DIR}/systemd/debian/postrm;${PROJECT_SOURCE_DIR}/systemd/debian/conffiles;${PROJECT_SOURCE_DIR}/systemd/debian/triggers")
set(CPACK_DEBIAN_PACKAGE_CONTROL_STRICT_PERMISSION ON)
include(CPack)
