#include "drivers/aravis_camera/camera_api.hpp"

namespace rivermap::drivers::aravis_camera {

const char* trigger_mode_name(TriggerMode m) {
  switch (m) {
    case TriggerMode::kFree: return "free";
    case TriggerMode::kSoftware: return "software";
    case TriggerMode::kLine0: return "line0";
  }
  return "unknown";
}

const char* frame_status_name(FrameStatus s) {
  switch (s) {
    case FrameStatus::kOk: return "ok";
    case FrameStatus::kTimeout: return "timeout";
    case FrameStatus::kMissingPackets: return "missing packets";
    case FrameStatus::kWrongPacketId: return "wrong packet id";
    case FrameStatus::kSizeMismatch: return "size mismatch";
    case FrameStatus::kAborted: return "aborted";
    case FrameStatus::kNotImage: return "not an image";
    case FrameStatus::kOther: return "other";
    case FrameStatus::kCount: break;
  }
  return "unknown";
}

const PixelFormatInfo* find_encoding(std::string_view encoding_name) {
  for (const PixelFormatInfo& f : kPixelFormats) {
    if (f.encoding_name == encoding_name) return &f;
  }
  return nullptr;
}

const PixelFormatInfo* find_encoding(msg::PixelEncoding encoding) {
  for (const PixelFormatInfo& f : kPixelFormats) {
    if (f.encoding == encoding) return &f;
  }
  return nullptr;
}

const PixelFormatInfo* find_pfnc(std::uint32_t pfnc) {
  for (const PixelFormatInfo& f : kPixelFormats) {
    if (f.pfnc == pfnc) return &f;
  }
  return nullptr;
}

const std::string* match_pixel_format(const PixelFormatInfo& info, const std::vector<std::string>& offered) {
  for (std::string_view want : info.names) {
    if (want.empty()) continue;
    for (const std::string& o : offered) {
      if (o == want) return &o;
    }
  }
  return nullptr;
}

Result<std::string> choose_pixel_format(std::string_view device, const PixelFormatInfo& info,
                                        const std::vector<std::string>& offered) {
  if (const std::string* m = match_pixel_format(info, offered)) return *m;
  std::string want;
  for (std::string_view n : info.names) {
    if (n.empty()) continue;
    if (!want.empty()) want += " or ";
    want += n;
  }
  std::string list, usable;
  for (const std::string& o : offered) {
    if (!list.empty()) list += ", ";
    list += o;
    for (const PixelFormatInfo& f : kPixelFormats) {
      for (std::string_view n : f.names) {
        if (!n.empty() && n == o) {
          if (!usable.empty()) usable += ", ";
          usable += std::string(f.encoding_name) + " (" + o + ")";
        }
      }
    }
  }
  return Status(ErrorCode::kUnsupported,
                std::string(device) + ": pixel format '" + std::string(info.encoding_name) + "' needs " + want +
                    ", which the camera does not offer; it offers: " + (list.empty() ? "nothing" : list) +
                    "; usable as rivermap encodings: " + (usable.empty() ? "none" : usable));
}

}  // namespace rivermap::drivers::aravis_camera
