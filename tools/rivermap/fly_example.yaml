# rivermap fly: the paper's payload on the board's ports. The Hokuyo
# UTM-30LX on USB (CDC-ACM), the sweep motor's quadrature encoder, the
# Hokuyo's sync output and the cameras' strobe on the board's GPIO, and a
# GigE stereo pair on its own Ethernet port, hardware-triggered (Line0). Every key not given keeps its
# default; `rivermap fly --help` lists the fly keys, each driver header its own.
fly:
  laser: scip+serial:///dev/ttyACM0
  encoder: gpiod://gpiochip0?a=17&b=18&index=27&laser_sync=22&camera_strobe=23&cpr=4096
  stereo_left: aravis://192.168.10.11
  stereo_right: aravis://192.168.10.12
  camera_strobe_offset_ns: 0       # strobe edge -> mid-exposure
  camera_strobe_tolerance_ms: 20
  duration_s: 0            # until SIGINT / SIGTERM
hokuyo:
  use_sync_pulse: true     # stamp scans with the GPIO sync pulse
  sync_pulse_offset_ns: 0
aravis_camera:
  pixel_format: bayer_rggb8
  trigger: line0
  fps: 15
  exposure_us: 4000
gpio_encoder:
  stall_timeout_ms: 200
  expect_rotation: true
dds:
  interfaces: [127.0.0.1]
  initial_peers: [127.0.0.1]
