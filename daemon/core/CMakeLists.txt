# libretarget: the numerical core. No I/O beyond the BVH reader/writer, no
# allocation per frame.
file(GLOB RT_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/rt_*.c)
add_library(retarget STATIC ${RT_CORE_SOURCES})
target_include_directories(retarget PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(retarget PUBLIC m)
set_target_properties(retarget PROPERTIES POSITION_INDEPENDENT_CODE ON)
