add_subdirectory(sim)
add_subdirectory(eval)
add_subdirectory(rivermap)
add_subdirectory(bench)
