# scip_emulator: a UTM-30LX speaking SCIP 2.0 over a pty or 127.0.0.1 TCP.
rivermap_library(rivermap_scip_emulator SOURCES scip_emulator.cpp DEPS rivermap_hokuyo_scip rivermap_core rivermap_record Threads::Threads)
add_executable(scip_emulator main.cpp $<TARGET_OBJECTS:rivermap_alloc_hook>)
target_compile_options(scip_emulator PRIVATE ${RIVERMAP_WARNINGS})
target_link_libraries(scip_emulator PRIVATE rivermap_scip_emulator)
