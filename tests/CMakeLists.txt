# Cross-module and end-to-end tests; unit tests sit in each module's test/.
rivermap_test(cli_test SOURCES cli/cli_test.cpp DEPS rivermap_core)
target_compile_definitions(cli_test PRIVATE RIVERMAP_CLI_PATH="$<TARGET_FILE:rivermap>")
add_dependencies(cli_test rivermap)
