# The rivermap command line.
# OpenCV draws `rivermap safe-velocity --png` and reads / writes `rivermap segment`'s images.
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
rivermap_library(rivermap_cli
  SOURCES cli.cpp cmd_run.cpp cmd_info.cpp cmd_record.cpp cmd_sim.cpp cmd_eval.cpp cmd_safe_velocity.cpp cmd_calibrate_laser.cpp
          cmd_import.cpp cmd_probe.cpp cmd_fly.cpp cmd_posegraph.cpp cmd_segment.cpp cmd_products.cpp cmd_report.cpp probe.cpp device_uri.cpp run_session.cpp default_mission.cpp
  DEPS rivermap_modules rivermap_river_segmenter rivermap_record rivermap_dds rivermap_flight rivermap_sim rivermap_eval
       rivermap_detection_confidence rivermap_calibrate_laser rivermap_import rivermap_hokuyo rivermap_v4l2_camera rivermap_aravis_camera rivermap_state_estimator_core rivermap_gpio_encoder rivermap_motor_emulator rivermap_products rivermap_report ${OpenCV_LIBS})
add_executable(rivermap main.cpp $<TARGET_OBJECTS:rivermap_alloc_hook>)
target_compile_options(rivermap PRIVATE ${RIVERMAP_WARNINGS})
target_link_libraries(rivermap PRIVATE rivermap_cli)

# libFuzzer target: arbitrary bytes through every device URI parser. The
# fuzz preset compiles every library with the fuzzer's instrumentation.
if(RIVERMAP_BUILD_FUZZERS)
  set(_uri_fuzz_flags -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined)
  add_executable(device_uri_fuzz test/device_uri_fuzz.cpp device_uri.cpp)
  target_include_directories(device_uri_fuzz PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_options(device_uri_fuzz PRIVATE ${RIVERMAP_WARNINGS} -g ${_uri_fuzz_flags})
  target_link_options(device_uri_fuzz PRIVATE ${_uri_fuzz_flags})
  target_link_libraries(device_uri_fuzz PRIVATE rivermap_hokuyo rivermap_gpio_encoder rivermap_motor_emulator
                                                rivermap_v4l2_camera rivermap_aravis_camera)
endif()
