# V4L2 camera: the ioctl seam (real and in-memory fake device) and the driver.
rivermap_library(rivermap_v4l2_camera
  SOURCES v4l2_device.cpp fake_v4l2_device.cpp v4l2_camera.cpp
  DEPS rivermap_msgs rivermap_config rivermap_clock Threads::Threads)

if(RIVERMAP_BUILD_TESTS)
  rivermap_test(v4l2_camera_test THREADED SOURCES test/v4l2_camera_test.cpp DEPS rivermap_v4l2_camera
    PROPERTIES TIMEOUT 60)
endif()
