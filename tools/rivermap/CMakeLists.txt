# The rivermap command line.
rivermap_library(rivermap_cli
  SOURCES cli.cpp cmd_run.cpp cmd_info.cpp cmd_record.cpp cmd_sim.cpp default_mission.cpp
  DEPS rivermap_modules rivermap_record rivermap_dds rivermap_flight rivermap_sim)
add_executable(rivermap main.cpp $<TARGET_OBJECTS:rivermap_alloc_hook>)
target_compile_options(rivermap PRIVATE ${RIVERMAP_WARNINGS})
target_link_libraries(rivermap PRIVATE rivermap_cli)
