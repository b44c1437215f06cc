# Test support: headers for tests. Every rivermap_test() binary also links
# the allocation hook's test variant (platform/runtime/alloc_hook.cpp), which
# counts malloc-family calls too; sanitizers own malloc, so not there.
add_library(rivermap_test_support INTERFACE)
target_include_directories(rivermap_test_support INTERFACE ${PROJECT_SOURCE_DIR})
if(NOT CMAKE_CXX_FLAGS MATCHES "sanitize")
  target_link_options(rivermap_test_support INTERFACE
    "LINKER:--wrap=malloc" "LINKER:--wrap=calloc" "LINKER:--wrap=realloc")
endif()
