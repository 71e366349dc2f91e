# What the command-line tools share: options, numbers, signals (tool.c) and
# atomic output files (outfile.c).
add_library(rttool STATIC tool.c outfile.c)
target_include_directories(rttool PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})

# retarget: the offline BVH tool
add_executable(retarget-tool retarget.c avatar_out.c)
set_target_properties(retarget-tool PROPERTIES OUTPUT_NAME retarget)
target_link_libraries(retarget-tool PRIVATE rttool retarget)
target_compile_definitions(retarget-tool PRIVATE RT_VERSION="${PROJECT_VERSION}")
install(TARGETS retarget-tool RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

# libretarget-client: the installed shared library (only the rtc_* API is
# exported; the wire code it is built from stays internal), its header and
# pkg-config file.
add_library(retarget-client SHARED rtc.c)
target_include_directories(retarget-client PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/retargetd>)
target_link_libraries(retarget-client PRIVATE rtwire)
target_compile_definitions(retarget-client PRIVATE RTC_BUILDING_SHARED)
target_link_options(retarget-client PRIVATE -Wl,--exclude-libs,ALL -Wl,--no-undefined)
set_target_properties(retarget-client PROPERTIES
  C_VISIBILITY_PRESET hidden
  VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR}
  PUBLIC_HEADER rtc.h)
# Relocatable: the prefix is found from where the .pc file is installed,
# so `cmake --install --prefix DIR` works too.
set(RTC_PC_DIR ${CMAKE_INSTALL_LIBDIR}/pkgconfig)
file(RELATIVE_PATH RTC_PC_TO_PREFIX /prefix/${RTC_PC_DIR} /prefix)
string(REGEX REPLACE "/$" "" RTC_PC_TO_PREFIX "${RTC_PC_TO_PREFIX}")
configure_file(libretarget-client.pc.in ${CMAKE_CURRENT_BINARY_DIR}/libretarget-client.pc @ONLY)
install(TARGETS retarget-client
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  PUBLIC_HEADER DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/retargetd)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/libretarget-client.pc DESTINATION ${RTC_PC_DIR})

# The same code as a static library, for the tools and the tests in this
# tree (they also use the wire helpers directly).
add_library(rtclient STATIC rtc.c)
target_include_directories(rtclient PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(rtclient PUBLIC rtwire)

pkg_check_modules(LIBLO REQUIRED IMPORTED_TARGET liblo)
add_executable(retarget-send retarget-send.c vmc_send.c)
target_link_libraries(retarget-send PRIVATE rttool rtclient retarget PkgConfig::LIBLO)
target_compile_definitions(retarget-send PRIVATE RT_VERSION="${PROJECT_VERSION}")

add_executable(retarget-sub retarget-sub.c recfile.c vmc_recv.c vmc_send.c)
target_link_libraries(retarget-sub PRIVATE rttool rtclient retarget PkgConfig::LIBLO)
target_compile_definitions(retarget-sub PRIVATE RT_VERSION="${PROJECT_VERSION}")

install(TARGETS retarget-send retarget-sub RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

# The Python example's generated module (clients/python/retarget_sub.py),
# when Debian's protobuf-compiler is installed.
find_program(PROTOC protoc)
if(PROTOC)
  set(RT_PB2 ${CMAKE_CURRENT_BINARY_DIR}/python/retarget_pb2.py)
  add_custom_command(
    OUTPUT ${RT_PB2}
    COMMAND ${CMAKE_COMMAND} -E make_directory ${CMAKE_CURRENT_BINARY_DIR}/python
    COMMAND ${PROTOC} --python_out=${CMAKE_CURRENT_BINARY_DIR}/python
            -I${PROJECT_SOURCE_DIR}/proto ${PROJECT_SOURCE_DIR}/proto/retarget.proto
    DEPENDS ${PROJECT_SOURCE_DIR}/proto/retarget.proto
    COMMENT "protoc --python_out retarget.proto")
  add_custom_target(retarget-python ALL DEPENDS ${RT_PB2})
else()
  message(STATUS "protoc not found (protobuf-compiler): clients/python/retarget_pb2.py is not generated")
endif()
