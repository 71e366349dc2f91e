# One fragment per module, so each suite is owned in one place.
file(GLOB RT_UNIT_FRAGMENTS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cmake)
foreach(f ${RT_UNIT_FRAGMENTS})
  include(${f})
endforeach()
