# drivers/: hardware seams. Each driver talks to the OS through a thin seam
# (transport, line source, ioctl, camera API) that tests replace with a fake
# or an emulator.
add_subdirectory(hokuyo)
add_subdirectory(gpio_encoder)
add_subdirectory(v4l2_camera)
add_subdirectory(aravis_camera)
