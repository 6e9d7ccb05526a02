// The README's example: feed one camera's YUYV buffers to a dflow model and read the mask.
//   dflow-camera-example model.xml frames.yuyv 640 480
#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "dflow/runtime.hpp"

int main(int argc, char** argv) {
  if (argc != 5) return std::fprintf(stderr, "usage: %s MODEL FRAMES.yuyv WIDTH HEIGHT\n", argv[0]), 2;
  try {
    dflow::Model model(argv[1]);         // compiled once; dflow::Options sets threads and precision
    dflow::Stream camera = model.stream();  // one per camera: its own state
    const int width = std::atoi(argv[3]), height = std::atoi(argv[4]);
    std::vector<std::uint8_t> buffer(dflow::frame_bytes(width, height, dflow::PixelFormat::YUYV));
    std::FILE* frames = std::fopen(argv[2], "rb");  // stands in for the V4L2 buffer queue
    if (!frames) throw dflow::Error(std::string(argv[2]) + " cannot be read (" + std::strerror(errno) + ")");
    while (std::fread(buffer.data(), 1, buffer.size(), frames) == buffer.size()) {
      const dflow::Result& r = camera.step({buffer.data(), buffer.size(), width, height, dflow::PixelFormat::YUYV});
      const long target = std::count(r.mask.begin(), r.mask.end(), 1);  // r.mask[y * width + x]: 1 = target
      std::printf("%ld target pixels, top-left probability %.3f\n", target, r.probability[0]);
    }
    std::fclose(frames);
    return 0;
  } catch (const dflow::Error& err) {  // a bad model, file or frame: one line naming it, as dflow-stream says it
    std::fprintf(stderr, "dflow-camera-example: %s\n", err.what());
    return 2;
  }
}
