// libFuzzer target: arbitrary bytes as a device URI through every URI parser
// (the CLI's split, the Hokuyo's, the encoder's, the motor emulator's, V4L2's
// and Aravis'). None may crash, hang or read out of bounds; each either
// returns a config or a Status.
#include <cstddef>
#include <cstdint>
#include <string>

#include "drivers/aravis_camera/aravis_camera.hpp"
#include "drivers/gpio_encoder/gpio_encoder_driver.hpp"
#include "drivers/v4l2_camera/v4l2_camera.hpp"
#include "tools/motor_emulator/motor_line_source.hpp"
#include "tools/rivermap/device_uri.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  const std::string uri(reinterpret_cast<const char*>(data), size);
  using namespace rivermap;
  auto parts = cli::split_uri(uri);
  if (parts) {
    auto scip = cli::make_scip_device(uri, *parts);
    (void)scip;
  }
  (void)drivers::gpio_encoder::parse_gpiod_uri(uri);
  (void)tools::motor_emulator::parse_motor_uri(uri);
  (void)drivers::v4l2_camera::parse_uri(uri);
  (void)drivers::aravis_camera::parse_uri(uri);
  // The same bytes behind each scheme, so that the parsers get past it.
  for (const char* scheme : {"scip+tcp://", "gpiod://", "gpiod+sim://?", "v4l2://", "aravis://"}) {
    const std::string u = std::string(scheme) + uri;
    auto p = cli::split_uri(u);
    if (p) (void)cli::make_scip_device(u, *p);
    (void)drivers::gpio_encoder::parse_gpiod_uri(u);
    (void)tools::motor_emulator::parse_motor_uri(u);
    (void)drivers::v4l2_camera::parse_uri(u);
    (void)drivers::aravis_camera::parse_uri(u);
  }
  return 0;
}
