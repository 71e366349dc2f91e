# The wire format: retarget.proto compiled with protoc-c at build time, plus
# the shared encode / split / reassemble helpers (rt_wire.c), as the static
# library rtwire used by the daemon and libretarget-client.
pkg_check_modules(PROTOBUF_C REQUIRED IMPORTED_TARGET libprotobuf-c)
find_program(PROTOC_C protoc-c REQUIRED)

set(RT_PB_C ${CMAKE_CURRENT_BINARY_DIR}/retarget.pb-c.c)
set(RT_PB_H ${CMAKE_CURRENT_BINARY_DIR}/retarget.pb-c.h)
add_custom_command(
  OUTPUT ${RT_PB_C} ${RT_PB_H}
  COMMAND ${PROTOC_C} --c_out=${CMAKE_CURRENT_BINARY_DIR} -I${CMAKE_CURRENT_SOURCE_DIR}
          ${CMAKE_CURRENT_SOURCE_DIR}/retarget.proto
  DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/retarget.proto
  COMMENT "protoc-c retarget.proto")

file(GLOB RTW_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/rt_wire*.c)
add_library(rtwire STATIC ${RT_PB_C} ${RTW_SOURCES})
target_include_directories(rtwire PUBLIC ${CMAKE_CURRENT_SOURCE_DIR} ${CMAKE_CURRENT_BINARY_DIR})
target_link_libraries(rtwire PUBLIC PkgConfig::PROTOBUF_C m)
set_target_properties(rtwire PROPERTIES POSITION_INDEPENDENT_CODE ON)

# The HID sensor report format (HID.md): descriptor, pack and parse of every
# report, as the static library rthid. It depends on nothing but libc: the
# daemon and the device emulators of the kernel-device tests both link it.
add_library(rthid STATIC ${CMAKE_CURRENT_SOURCE_DIR}/rt_hid.c)
target_include_directories(rthid PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
set_target_properties(rthid PROPERTIES POSITION_INDEPENDENT_CODE ON)
