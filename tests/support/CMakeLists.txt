# Test support: the allocation counter every module test links.
add_library(rivermap_test_support STATIC alloc_counter.cpp)
target_include_directories(rivermap_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_options(rivermap_test_support PRIVATE ${RIVERMAP_WARNINGS})
# Sanitizers own malloc; there only operator new is hooked.
if(NOT CMAKE_CXX_FLAGS MATCHES "sanitize")
  target_compile_definitions(rivermap_test_support PRIVATE RIVERMAP_WRAP_MALLOC)
  target_link_options(rivermap_test_support INTERFACE
    "LINKER:--wrap=malloc" "LINKER:--wrap=calloc" "LINKER:--wrap=realloc")
endif()
