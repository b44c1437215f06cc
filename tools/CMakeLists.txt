add_subdirectory(sim)
add_subdirectory(rivermap)
add_subdirectory(bench)
