# The laser's detection-confidence / safe-velocity model (paper eq. 2-6).
rivermap_library(rivermap_detection_confidence SOURCES detection_confidence.cpp DEPS rivermap_core)
if(RIVERMAP_BUILD_TESTS)
  rivermap_test(detection_confidence_test SOURCES test/detection_confidence_test.cpp DEPS rivermap_detection_confidence)
endif()
