# Support for running the aarch64 build's tests under QEMU user mode; built only
# when cross-compiling (platform/aarch64/toolchain.cmake).
add_library(rivermap_qemu_socket_shim SHARED qemu_socket_shim.c)
target_link_libraries(rivermap_qemu_socket_shim PRIVATE ${CMAKE_DL_LIBS})
set_target_properties(rivermap_qemu_socket_shim PROPERTIES
  LIBRARY_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/aarch64")

# The instruction counter's known-answer test: needs the host-built plugin
# (aarch64.sh passes RIVERMAP_INSN_PLUGIN) and the plugin-capable qemu-aarch64.
add_executable(insn_count_probe insn_count_probe.cpp)
target_link_libraries(insn_count_probe PRIVATE rivermap_runtime)
set(RIVERMAP_INSN_PLUGIN "" CACHE FILEPATH "Host-built tools/aarch64/insn_count.c plugin")
find_program(RIVERMAP_QEMU_AARCH64_PLUGINS qemu-aarch64)
if(RIVERMAP_BUILD_TESTS AND RIVERMAP_INSN_PLUGIN AND RIVERMAP_QEMU_AARCH64_PLUGINS)
  add_test(NAME InsnCount.ProbeLoopsAreCountedPerModule
           COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/insn_count_test.sh ${RIVERMAP_QEMU_AARCH64_PLUGINS}
                   ${RIVERMAP_INSN_PLUGIN} ${RIVERMAP_AARCH64_SYSROOT} $<TARGET_FILE:insn_count_probe>
                   ${CMAKE_CURRENT_BINARY_DIR}/insn_probe)
  set_tests_properties(InsnCount.ProbeLoopsAreCountedPerModule PROPERTIES LABELS unit)
endif()
