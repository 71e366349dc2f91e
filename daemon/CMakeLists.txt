# retargetd (the daemon) and retargetctl. The numerical core is daemon/core
# (libretarget); the wire format is proto/ (rtwire). The daemon's modules
# are a static library so the tests can link them one by one.
# sd_notify, sd_watchdog_enabled, sd_listen_fds (a no-op without systemd)
pkg_check_modules(LIBSYSTEMD REQUIRED IMPORTED_TARGET libsystemd)
# sensor devices (inputs/devices/): hidapi's hidraw backend, libusb-1.0 for
# vendor-class devices, libudev for hot-plug; the hidraw readers are threads
pkg_check_modules(HIDAPI REQUIRED IMPORTED_TARGET hidapi-hidraw)
pkg_check_modules(LIBUSB REQUIRED IMPORTED_TARGET libusb-1.0)
pkg_check_modules(LIBUDEV REQUIRED IMPORTED_TARGET libudev)
# OSC for the VMC protocol (outputs/rd_out_vmc.c)
pkg_check_modules(LIBLO REQUIRED IMPORTED_TARGET liblo)
find_package(Threads REQUIRED)

# Every input adapter (inputs/rd_in_*.c, inputs/devices/rd_in_*.c) and
# publisher (outputs/rd_out_*.c) is picked up by name: adding one is its
# file and its line in inputs/rd_input.c or outputs/rd_output.c.
file(GLOB RD_ADAPTERS CONFIGURE_DEPENDS
  ${CMAKE_CURRENT_SOURCE_DIR}/inputs/rd_in_*.c
  ${CMAKE_CURRENT_SOURCE_DIR}/inputs/*/rd_in_*.c
  ${CMAKE_CURRENT_SOURCE_DIR}/outputs/rd_out_*.c)
add_library(retargetd-modules STATIC
  rd_daemon.c rd_host.c
  base/rd_loop.c base/rd_log.c base/rd_hist.c base/rd_ring.c
  config/rd_config.c config/rd_devcfg.c config/rd_profile.c config/rd_parse.c
  config/rd_ini.c config/rd_settings.c
  udp/rd_udp.c udp/rd_cookie.c
  inputs/rd_input.c ${RD_ADAPTERS}
  inputs/devices/rd_device.c inputs/devices/rd_hid.c inputs/devices/rd_usb.c
  streams/rd_stream.c
  outputs/rd_output.c
  control/rd_control.c)
target_include_directories(retargetd-modules PUBLIC ${CMAKE_CURRENT_SOURCE_DIR}
  base config udp inputs inputs/devices streams outputs control)
target_link_libraries(retargetd-modules PUBLIC retarget rtwire PkgConfig::LIBSYSTEMD m
  rthid PkgConfig::HIDAPI PkgConfig::LIBUSB PkgConfig::LIBUDEV PkgConfig::LIBLO Threads::Threads)
target_compile_definitions(retargetd-modules PUBLIC RD_VERSION="${PROJECT_VERSION}")

add_executable(retargetd retargetd.c)
target_link_libraries(retargetd PRIVATE retargetd-modules)
install(TARGETS retargetd RUNTIME DESTINATION ${CMAKE_INSTALL_SBINDIR})

# the man pages' option lists from the settings table (not installed):
# the man_settings test checks them and the example config's [daemon]
# defaults, --update rewrites the lists
add_executable(rd-settings-doc config/rd_settings_doc.c)
target_link_libraries(rd-settings-doc PRIVATE retargetd-modules)
add_test(NAME man_settings
  COMMAND rd-settings-doc --check ${PROJECT_SOURCE_DIR}/docs/man
          ${PROJECT_SOURCE_DIR}/systemd/retargetd.conf.example)

add_executable(retargetctl retargetctl.c)
target_compile_definitions(retargetctl PRIVATE RD_VERSION="${PROJECT_VERSION}")
install(TARGETS retargetctl RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
# the systemd units, sysusers, udev, the default config and the man pages
# are installed by the top-level CMakeLists.txt

# The loopback latency benchmark (bench/latency.sh runs it): N actors
# streaming at 120 Hz and one subscriber, in one process.
if(EXISTS ${PROJECT_SOURCE_DIR}/bench/latency.c)
  add_executable(retargetd-latency ${PROJECT_SOURCE_DIR}/bench/latency.c)
  target_link_libraries(retargetd-latency PRIVATE retarget rtwire m)
endif()
