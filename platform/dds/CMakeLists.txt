# rivermap_dds: the Fast DDS 2.9 participant, loopback-confined by default
# (confinement and QoS: dds.hpp header comment).
rivermap_library(rivermap_dds SOURCES dds.cpp DEPS rivermap_msgs rivermap_config fastrtps)

if(RIVERMAP_BUILD_TESTS)
  # Opens real sockets and shared-memory segments; each test picks its DDS
  # domain from its pid so that parallel ctest runs stay apart.
  rivermap_test(dds_test THREADED SOURCES test/dds_test.cpp DEPS rivermap_dds)
endif()
