# vm_devices: the device code against real kernel devices. QEMU (TCG) boots
# Debian's own kernel (fetched with apt-get download at test time into
# tests/vm/vm/cache in this build tree, never installed) with an initramfs of
# busybox, the modules, systemd-udevd and our binaries; in the guest, uhid
# and USB gadgets on dummy_hcd (f_hid, FunctionFS) play a suit recording
# made here from a real take. See vm-run.sh, guest/checks.sh (the devices,
# through hidapi and libusb directly) and guest/daemon.sh (retargetd).
find_package(Threads REQUIRED)
pkg_check_modules(VM_HIDRAW IMPORTED_TARGET hidapi-hidraw libudev)
pkg_check_modules(VM_HIDLIBUSB IMPORTED_TARGET hidapi-libusb libusb-1.0)

# the recording: the default suit layout on CMU 13_29, every 4th frame (30 Hz)
add_executable(suit-record suit-record.c)
target_link_libraries(suit-record PRIVATE retarget rthid)
set(VM_REC ${CMAKE_CURRENT_BINARY_DIR}/suit.rec)
add_custom_command(OUTPUT ${VM_REC}
  COMMAND suit-record ${RT_TEST_DATA}/cmu-mb_13_29-short.bvh ${VM_REC} --every 4 --noise-mm 2
  DEPENDS suit-record ${RT_TEST_DATA}/cmu-mb_13_29-short.bvh VERBATIM)
add_custom_target(vm-recording ALL DEPENDS ${VM_REC})

# the counters, polled by the guest checks (vm-ctl.c says why unsanitized)
add_executable(vm-ctl vm-ctl.c)
if(RT_SANITIZE)
  target_compile_options(vm-ctl PRIVATE -fno-sanitize=all)
  target_link_options(vm-ctl PRIVATE -fno-sanitize=all)
endif()

add_executable(vm-suit vm-suit.c)
target_link_libraries(vm-suit PRIVATE rthid Threads::Threads)

if(VM_HIDRAW_FOUND AND VM_HIDLIBUSB_FOUND)
  add_executable(vm-hidraw vm-probe.c)
  target_link_libraries(vm-hidraw PRIVATE rthid PkgConfig::VM_HIDRAW)
  add_executable(vm-libusb vm-probe.c)
  target_compile_definitions(vm-libusb PRIVATE VM_LIBUSB)
  target_link_libraries(vm-libusb PRIVATE rthid PkgConfig::VM_HIDLIBUSB)

  file(GENERATE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/vm-manifest CONTENT
"guest ${CMAKE_CURRENT_SOURCE_DIR}/guest
bin $<TARGET_FILE:vm-suit>
bin $<TARGET_FILE:vm-ctl>
bin $<TARGET_FILE:vm-hidraw>
bin $<TARGET_FILE:vm-libusb>
bin $<TARGET_FILE:retargetd>
bin $<TARGET_FILE:retargetctl>
bin $<TARGET_FILE:retarget-sub>
file ${VM_REC} /opt/rt/data/suit.rec
file ${RT_TEST_DATA}/cmu-mb_13_29-short.bvh /opt/rt/data/wearer.bvh
file ${PROJECT_SOURCE_DIR}/systemd/udev/70-retargetd.rules /usr/lib/udev/rules.d/70-retargetd.rules
env RT_SANITIZE=$<BOOL:${RT_SANITIZE}>
")
  add_test(NAME vm_devices
    COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/vm-run.sh ${CMAKE_CURRENT_BINARY_DIR}/vm-manifest
            ${CMAKE_CURRENT_BINARY_DIR}/vm)
  set_tests_properties(vm_devices PROPERTIES TIMEOUT 300 SKIP_RETURN_CODE 77)
else()
  add_test(NAME vm_devices COMMAND sh -c
    "echo 'vm_devices: hidapi (hidraw, libusb), libusb-1.0 or libudev development files missing: run scripts/install-deps --tests'; exit 1")
endif()
