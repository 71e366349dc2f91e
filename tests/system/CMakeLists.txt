# System tests: retargetd as systemd runs it (the notify protocol, the
# watchdog, socket activation), the units (systemd-analyze verify and
# security), and the Debian package. Each skips (77) when the tool it needs
# is not installed.
add_executable(rd-probe probe.c)
target_link_libraries(rd-probe PRIVATE rtwire)

find_program(PYTHON3 python3)
if(PYTHON3)
  add_test(NAME system_notify
    COMMAND ${PYTHON3} ${CMAKE_CURRENT_SOURCE_DIR}/test_notify.py
            $<TARGET_FILE:retargetd> $<TARGET_FILE:rd-probe>)
  set_tests_properties(system_notify PROPERTIES TIMEOUT 90 SKIP_RETURN_CODE 77
    ENVIRONMENT "RD_SANITIZE=$<BOOL:${RT_SANITIZE}>")
endif()

add_test(NAME system_socket_activation
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_socket_activation.sh
          $<TARGET_FILE:retargetd> $<TARGET_FILE:rd-probe> $<TARGET_FILE:retargetctl>)
set_tests_properties(system_socket_activation PROPERTIES TIMEOUT 60 SKIP_RETURN_CODE 77)

add_test(NAME system_units
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_units.sh ${PROJECT_SOURCE_DIR}/systemd
          $<TARGET_FILE:retargetd> $<TARGET_FILE:retargetctl>)
set_tests_properties(system_units PROPERTIES TIMEOUT 60 SKIP_RETURN_CODE 77)

add_test(NAME system_deb
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_deb.sh ${CMAKE_BINARY_DIR} ${CMAKE_INSTALL_PREFIX})
set_tests_properties(system_deb PROPERTIES TIMEOUT 300 SKIP_RETURN_CODE 77)

add_test(NAME system_install
  COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_install.sh ${CMAKE_BINARY_DIR})
set_tests_properties(system_install PROPERTIES TIMEOUT 120)

# apt install / purge of the package in a fresh minbase Debian 12 (an
# overlay of a debootstrap cached by debian_root.sh, shared with system_boot).
# Release builds only: a sanitizer build's binaries need libasan, which a
# fresh Debian does not have (and the package is the release one).
if(NOT RT_SANITIZE)
  add_test(NAME system_deb_apt
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_deb_apt.sh ${CMAKE_BINARY_DIR} ${CMAKE_INSTALL_PREFIX})
  set_tests_properties(system_deb_apt PROPERTIES TIMEOUT 900 SKIP_RETURN_CODE 77)
endif()

# The package under a real systemd: a cached Debian 12 root booted with
# systemd-nspawn, the .deb installed with apt, the service driven through
# systemctl (test_boot.sh lists the checks). Release builds only, as above.
if(NOT RT_SANITIZE)
  add_test(NAME system_boot
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/test_boot.sh ${CMAKE_BINARY_DIR} ${CMAKE_INSTALL_PREFIX}
            ${PROJECT_SOURCE_DIR})
  set_tests_properties(system_boot PROPERTIES TIMEOUT 1000 SKIP_RETURN_CODE 77)
endif()
