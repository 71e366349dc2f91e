# libretarget: the numerical core. No I/O beyond reading BVH / glTF files
# and writing BVH, no allocation per frame. jansson parses glTF's JSON
# (rt_gltf.c says why jansson).
file(GLOB RT_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/rt_*.c)
add_library(retarget STATIC ${RT_CORE_SOURCES})
target_include_directories(retarget PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
pkg_check_modules(JANSSON REQUIRED IMPORTED_TARGET jansson)
target_link_libraries(retarget PUBLIC m PRIVATE PkgConfig::JANSSON)
set_target_properties(retarget PROPERTIES POSITION_INDEPENDENT_CODE ON)
