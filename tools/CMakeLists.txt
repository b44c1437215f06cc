add_subdirectory(rivermap)
add_subdirectory(bench)
