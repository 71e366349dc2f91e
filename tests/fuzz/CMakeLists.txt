# libFuzzer targets (issue 19). Built only in a tree configured with
#   CC=clang cmake -S . -B build-fuzz -DRT_FUZZ=ON
# which builds nothing else (the top-level CMakeLists stops after the
# libraries these need). Run them with tests/fuzz/run-fuzz (bounded, from
# tests/run-all) or tests/fuzz/run-long.
function(rt_fuzz name)
  add_executable(${name} ${ARGN})
  target_link_options(${name} PRIVATE -fsanitize=fuzzer)
endfunction()

rt_fuzz(fuzz_bvh fuzz_bvh.c)
target_link_libraries(fuzz_bvh PRIVATE retarget)

rt_fuzz(fuzz_wire fuzz_wire.c)
target_link_libraries(fuzz_wire PRIVATE rtwire)

rt_fuzz(fuzz_hid fuzz_hid.c)
target_link_libraries(fuzz_hid PRIVATE rthid)

# libretarget-client's handler, compiled in (fuzz_client.c includes rtc.c)
rt_fuzz(fuzz_client fuzz_client.c)
target_include_directories(fuzz_client PRIVATE ${PROJECT_SOURCE_DIR}/clients)
target_link_libraries(fuzz_client PRIVATE rtwire retarget)

# The config reader through rd_config_build: daemon/config/ (our INI
# reader, the settings table, the value parsers) and the log.
set(RD_CFG_SOURCES
  ${PROJECT_SOURCE_DIR}/daemon/config/rd_config.c ${PROJECT_SOURCE_DIR}/daemon/config/rd_devcfg.c
  ${PROJECT_SOURCE_DIR}/daemon/config/rd_ini.c ${PROJECT_SOURCE_DIR}/daemon/config/rd_parse.c
  ${PROJECT_SOURCE_DIR}/daemon/config/rd_settings.c ${PROJECT_SOURCE_DIR}/daemon/base/rd_log.c)
rt_fuzz(fuzz_config fuzz_config.c ${RD_CFG_SOURCES})
target_include_directories(fuzz_config PRIVATE ${PROJECT_SOURCE_DIR}/daemon/config
  ${PROJECT_SOURCE_DIR}/daemon/base)
target_link_libraries(fuzz_config PRIVATE retarget rtwire)

# The seed writer (real data -> datagrams, HID reports): a plain program.
add_executable(fuzz_seeds fuzz_seeds.c)
target_link_libraries(fuzz_seeds PRIVATE retarget rtwire rthid m)
