# The rivermap command line.
# OpenCV draws `rivermap safe-velocity --png`.
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
rivermap_library(rivermap_cli
  SOURCES cli.cpp cmd_run.cpp cmd_info.cpp cmd_record.cpp cmd_sim.cpp cmd_eval.cpp cmd_safe_velocity.cpp cmd_calibrate_laser.cpp
          cmd_import.cpp cmd_probe.cpp cmd_fly.cpp probe.cpp device_uri.cpp run_session.cpp default_mission.cpp
  DEPS rivermap_modules rivermap_record rivermap_dds rivermap_flight rivermap_sim rivermap_eval
       rivermap_detection_confidence rivermap_calibrate_laser rivermap_import rivermap_hokuyo rivermap_v4l2_camera rivermap_gpio_encoder rivermap_motor_emulator ${OpenCV_LIBS})
add_executable(rivermap main.cpp $<TARGET_OBJECTS:rivermap_alloc_hook>)
target_compile_options(rivermap PRIVATE ${RIVERMAP_WARNINGS})
target_link_libraries(rivermap PRIVATE rivermap_cli)
