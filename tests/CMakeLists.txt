# Cross-module and end-to-end tests; unit tests sit in each module's test/.

# The rivermap command that the CLI tests run. Cross-compiled, it runs under
# the emulator: through a host shell wrapper, so the tests' commands stay as
# they are (nothing here registers an aarch64 binary with the kernel).
set(RIVERMAP_CLI "$<TARGET_FILE:rivermap>")
if(CMAKE_CROSSCOMPILING AND CMAKE_CROSSCOMPILING_EMULATOR)
  list(JOIN CMAKE_CROSSCOMPILING_EMULATOR "' '" _rivermap_emulator)
  file(GENERATE OUTPUT ${CMAKE_BINARY_DIR}/emulated/rivermap
       CONTENT "#!/bin/sh\nexec '${_rivermap_emulator}' '$<TARGET_FILE:rivermap>' \"$@\"\n"
       FILE_PERMISSIONS OWNER_READ OWNER_WRITE OWNER_EXECUTE GROUP_READ GROUP_EXECUTE WORLD_READ WORLD_EXECUTE)
  set(RIVERMAP_CLI "${CMAKE_BINARY_DIR}/emulated/rivermap")
endif()

# A 20 s slice of the smoke mission, generated once for the CLI tests.
set(RIVERMAP_TEST_MISSION ${CMAKE_BINARY_DIR}/test-data/smoke20.mcap)
add_test(NAME cli_mission_fixture
         COMMAND rivermap sim --mission smoke --seed 3 --duration 20 --camera-rate 1 --out ${RIVERMAP_TEST_MISSION})
set(_rivermap_fixture_properties FIXTURES_SETUP cli_mission TIMEOUT 600 COST 2000)
rivermap_scale_timeouts(_rivermap_fixture_properties)
set_tests_properties(cli_mission_fixture PROPERTIES ${_rivermap_fixture_properties})

# The deterministic replays and exit codes (cli_test), and the threaded runs:
# the realtime runtime and the live recorder (cli_threads_test; release and
# asan-ubsan run it, the tsan build leaves the CLI out: NO_TSAN).
rivermap_test(cli_test SOURCES cli/cli_test.cpp DEPS rivermap_core
              PROPERTIES TIMEOUT 600 FIXTURES_REQUIRED cli_mission)
rivermap_test(cli_threads_test THREADED NO_TSAN SOURCES cli/cli_threads_test.cpp DEPS rivermap_core
              PROPERTIES TIMEOUT 600 FIXTURES_REQUIRED cli_mission)
foreach(t cli_test cli_threads_test)
  target_compile_definitions(${t} PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}"
                                          RIVERMAP_TEST_MISSION="${RIVERMAP_TEST_MISSION}")
  add_dependencies(${t} rivermap)
endforeach()

# The default mission is generated once into build/test-cache (shared by the
# presets) and replayed; generating it takes minutes.
rivermap_test(default_mission_test SOURCES cli/default_mission_test.cpp
              PROPERTIES TIMEOUT 900 FIXTURES_REQUIRED cli_mission HEAVY)
target_compile_definitions(default_mission_test PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}"
                                                        RIVERMAP_TEST_MISSION="${RIVERMAP_TEST_MISSION}"
                                                        RIVERMAP_SHARED_TEST_CACHE="${CMAKE_SOURCE_DIR}/build/test-cache")
add_dependencies(default_mission_test rivermap)

# `rivermap run` / `rivermap products`: the mission products and their bad inputs (fixture).
rivermap_test(products_cli_test HEAVY SOURCES cli/products_cli_test.cpp PROPERTIES TIMEOUT 600 FIXTURES_REQUIRED cli_mission)
target_compile_definitions(products_cli_test PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}"
                                                     RIVERMAP_TEST_MISSION="${RIVERMAP_TEST_MISSION}"
                                                     RIVERMAP_SHARED_RUN_DIR="${CMAKE_BINARY_DIR}/test-data/mission_run")
add_dependencies(products_cli_test rivermap)

# `rivermap sim --path-obstacles` + the safety graph + `rivermap eval`: issue 4's
# stopping-distance check on a 14 s flight it generates (about 15 s).
rivermap_test(path_obstacles_cli_test HEAVY SOURCES cli/path_obstacles_cli_test.cpp PROPERTIES TIMEOUT 600)
target_compile_definitions(path_obstacles_cli_test PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}")
add_dependencies(path_obstacles_cli_test rivermap)

# `rivermap safe-velocity` against the detection-confidence library (no fixture).
rivermap_test(safe_velocity_cli_test SOURCES cli/safe_velocity_cli_test.cpp DEPS rivermap_detection_confidence)
target_compile_definitions(safe_velocity_cli_test PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}")
add_dependencies(safe_velocity_cli_test rivermap)

# `rivermap eval` on a hand-made recording and run directory (no fixture).
rivermap_test(eval_cli_test SOURCES cli/eval_cli_test.cpp DEPS rivermap_record PROPERTIES TIMEOUT 120)
target_compile_definitions(eval_cli_test PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}")
add_dependencies(eval_cli_test rivermap)

# `rivermap calibrate-laser` on a short recording it generates and on hand-made ones (no fixture).
rivermap_test(calibrate_laser_cli_test SOURCES cli/calibrate_laser_cli_test.cpp DEPS rivermap_record PROPERTIES TIMEOUT 300)
target_compile_definitions(calibrate_laser_cli_test PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}")
add_dependencies(calibrate_laser_cli_test rivermap)

# `rivermap probe` against the SCIP emulator and stand-ins for broken devices (no fixture).
rivermap_test(probe_cli_test THREADED NO_TSAN SOURCES cli/probe_cli_test.cpp DEPS rivermap_scip_emulator PROPERTIES TIMEOUT 120)
target_compile_definitions(probe_cli_test PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}")
add_dependencies(probe_cli_test rivermap)

# `rivermap fly` with the SCIP emulator, the motor emulator and a replay of the fixture mission.
rivermap_test(fly_cli_test THREADED NO_TSAN SOURCES cli/fly_cli_test.cpp DEPS rivermap_scip_emulator rivermap_record
              PROPERTIES TIMEOUT 180 FIXTURES_REQUIRED cli_mission)
target_compile_definitions(fly_cli_test PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}"
                                                RIVERMAP_TEST_MISSION="${RIVERMAP_TEST_MISSION}"
                                                RIVERMAP_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
add_dependencies(fly_cli_test rivermap)

# `rivermap posegraph` on g2o graphs the test writes (no fixture).
rivermap_test(posegraph_cli_test SOURCES cli/posegraph_cli_test.cpp DEPS rivermap_state_estimator_core PROPERTIES TIMEOUT 120)
target_compile_definitions(posegraph_cli_test PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}")
add_dependencies(posegraph_cli_test rivermap)

# `rivermap segment` on synthetic river scenes the test draws with OpenCV (no fixture).
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs)
rivermap_test(segment_cli_test SOURCES cli/segment_cli_test.cpp DEPS ${OpenCV_LIBS} PROPERTIES TIMEOUT 120)
target_include_directories(segment_cli_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(segment_cli_test PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}")
add_dependencies(segment_cli_test rivermap)

# `rivermap report` on a run of the fixture mission (the run is shared by the
# tests under a lock in build/test-data/mission_run, with products_cli_test), its exit codes, and the
# page in headless Chromium (skipped without chromium on PATH).
rivermap_test(report_cli_test HEAVY SOURCES cli/report_cli_test.cpp DEPS ${OpenCV_LIBS}
              PROPERTIES TIMEOUT 300 FIXTURES_REQUIRED cli_mission)
target_include_directories(report_cli_test SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(report_cli_test PRIVATE RIVERMAP_CLI_PATH="${RIVERMAP_CLI}"
                                                   RIVERMAP_TEST_MISSION="${RIVERMAP_TEST_MISSION}"
                                                   RIVERMAP_REPORT_TEST_DIR="${CMAKE_BINARY_DIR}/test-data/mission_run")
add_dependencies(report_cli_test rivermap)
