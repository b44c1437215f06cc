# Message types: one IDL file per concern in msg/. fastddsgen generates the
# C++ types and PubSubTypes at build time (never committed); the IDL text is
# also embedded, with its includes resolved, as the MCAP schema (omgidl).

set(RIVERMAP_IDL_FILES
  common laser_scan encoder image imu gps altimeter point_cloud pose river
  obstacle velocity_limits collision health ground_truth visual_odometry canopy)
# Files that define only enums/constants get no PubSubTypes from fastddsgen.
set(RIVERMAP_IDL_NO_TOPIC common)

find_program(FASTDDSGEN fastddsgen REQUIRED)
set(GEN_DIR ${CMAKE_BINARY_DIR}/generated/msg)
file(MAKE_DIRECTORY ${GEN_DIR})

set(gen_sources)
set(gen_outputs)
set(idl_paths)
foreach(name IN LISTS RIVERMAP_IDL_FILES)
  list(APPEND idl_paths ${CMAKE_CURRENT_SOURCE_DIR}/msg/${name}.idl)
  set(outs ${GEN_DIR}/${name}.h ${GEN_DIR}/${name}.cxx)
  if(NOT name IN_LIST RIVERMAP_IDL_NO_TOPIC)
    list(APPEND outs ${GEN_DIR}/${name}PubSubTypes.h ${GEN_DIR}/${name}PubSubTypes.cxx)
  endif()
  list(APPEND gen_outputs ${outs})
  foreach(o IN LISTS outs)
    if(o MATCHES "\\.cxx$")
      list(APPEND gen_sources ${o})
    endif()
  endforeach()
endforeach()
# One fastddsgen run for every file: each run is a JVM start of ~3 s, and the
# files include each other anyway.
add_custom_command(
  OUTPUT ${gen_outputs}
  COMMAND ${FASTDDSGEN} -typeros2 -replace -I ${CMAKE_CURRENT_SOURCE_DIR}/msg -d ${GEN_DIR} ${idl_paths}
  DEPENDS ${idl_paths}
  COMMENT "fastddsgen: ${RIVERMAP_IDL_FILES}"
  VERBATIM)

# Embedded schema text, one string per IDL file with includes inlined and
# preprocessor lines dropped, so each schema stands alone.
set(schema_cpp ${CMAKE_BINARY_DIR}/generated/idl_schemas.cpp)
add_custom_command(
  OUTPUT ${schema_cpp}
  COMMAND ${CMAKE_COMMAND} -DIDL_DIR=${CMAKE_CURRENT_SOURCE_DIR}/msg "-DIDL_FILES=${RIVERMAP_IDL_FILES}"
          -DOUT=${schema_cpp} -P ${CMAKE_CURRENT_SOURCE_DIR}/embed_schemas.cmake
  DEPENDS ${idl_paths} ${CMAKE_CURRENT_SOURCE_DIR}/embed_schemas.cmake
  COMMENT "embedding IDL schemas"
  VERBATIM)

# Generated code: built without the project's warning flags.
add_library(rivermap_msgs_gen STATIC ${gen_sources} ${schema_cpp})
target_include_directories(rivermap_msgs_gen PUBLIC ${GEN_DIR})
target_link_libraries(rivermap_msgs_gen PUBLIC fastcdr fastrtps)
# Its PubSubTypes sources share these headers (cmake/RivermapPch.cmake):
# imagePubSubTypes.cxx compiled in 2.6 s with them precompiled, 5.5 s
# without. The type sources need only Fast CDR's and are faster without
# (image.cxx: 2.0 s, against 2.9 s with them).
if(RIVERMAP_PCH_ACTIVE)
  target_precompile_headers(rivermap_msgs_gen PRIVATE
    <fastcdr/Cdr.h> <fastcdr/FastBuffer.h> <fastcdr/exceptions/BadParamException.h>
    <fastdds/dds/topic/TopicDataType.hpp> <fastrtps/utils/fixed_size_string.hpp> <fastrtps/utils/md5.h>
    <array> <bitset> <map> <string> <utility> <vector>)
  set(type_sources ${gen_sources})
  list(FILTER type_sources EXCLUDE REGEX "PubSubTypes\\.cxx$")
  set_source_files_properties(${type_sources} ${schema_cpp} PROPERTIES SKIP_PRECOMPILE_HEADERS ON)
endif()

# The typed topic table (topics.hpp) and type-erased codecs over it.
rivermap_library(rivermap_msgs SOURCES topics.cpp DEPS rivermap_msgs_gen rivermap_core)
