# Aravis camera driver (GigE Vision / USB3 Vision): the camera seam, its
# Aravis implementation, the driver and the stereo pair. Aravis and GLib are
# linked privately; their headers come through the imported pkg-config target
# and are therefore system includes (their warnings are not ours).
find_package(PkgConfig REQUIRED)
pkg_check_modules(ARAVIS REQUIRED IMPORTED_TARGET aravis-0.8)

rivermap_library(rivermap_aravis_camera
  SOURCES camera_api.cpp scripted_camera.cpp aravis_api.cpp aravis_camera.cpp stereo_pair.cpp
  DEPS rivermap_msgs rivermap_config rivermap_clock rivermap_core Threads::Threads
  NO_PCH)
target_link_libraries(rivermap_aravis_camera PRIVATE PkgConfig::ARAVIS)

if(RIVERMAP_BUILD_TESTS)
  # Driver logic against the scripted camera: no Aravis at run time.
  rivermap_test(aravis_camera_test THREADED SOURCES test/aravis_camera_test.cpp
    DEPS rivermap_aravis_camera PROPERTIES TIMEOUT 60)
  # Against Aravis' own fake cameras: arv-fake-gv-camera-0.8 on 127.0.0.1
  # (a child process per test) and the in-process "Fake" interface. The GigE
  # fake binds UDP 127.0.0.1:3956, so these tests hold a ctest resource lock
  # and never run two at once. Outside sanitizer builds the binary also
  # interposes malloc to count what Aravis/GLib allocate (test/malloc_count.cpp).
  set(_arv_fake_sources test/aravis_fake_test.cpp)
  if(NOT RIVERMAP_SANITIZED)
    list(APPEND _arv_fake_sources test/malloc_count.cpp)
  endif()
  rivermap_test(aravis_fake_camera_test THREADED SOURCES ${_arv_fake_sources}
    DEPS rivermap_aravis_camera PROPERTIES TIMEOUT 120 RESOURCE_LOCK aravis_gige_3956)
  if(NOT RIVERMAP_SANITIZED)
    target_compile_definitions(aravis_fake_camera_test PRIVATE RIVERMAP_COUNT_LIBRARY_MALLOC=1)
  endif()
endif()
