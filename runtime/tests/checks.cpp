// The runtime's bad-input checks, run by tests/test_runtime.py: each case prints its name and the
// error it raised ("no error" fails the test), so the messages are checked from Python.
//   dflow-runtime-checks MODEL
#include <cstdio>
#include <functional>
#include <string>
#include <vector>

#include "dflow/runtime.hpp"

int main(int argc, char** argv) {
  if (argc != 2) return std::fprintf(stderr, "usage: %s MODEL\n", argv[0]), 2;
  dflow::Model model(argv[1]);
  const int w = model.metadata().width, h = model.metadata().height;
  dflow::Stream stream = model.stream();
  std::vector<std::uint8_t> rgb(dflow::frame_bytes(w, h, dflow::PixelFormat::RGB), 128);
  std::vector<std::uint8_t> yuyv(dflow::frame_bytes(w + 1, h, dflow::PixelFormat::YUYV), 128);
  using F = dflow::PixelFormat;
  const std::vector<std::pair<std::string, std::function<void()>>> cases = {
      {"null", [&] { stream.step({nullptr, rgb.size(), w, h, F::RGB}); }},
      {"short", [&] { stream.step({rgb.data(), rgb.size() - 1, w, h, F::RGB}); }},
      {"odd_yuyv", [&] { stream.step({yuyv.data(), yuyv.size(), w + 1, h, F::YUYV}); }},
      {"smaller", [&] { stream.step({rgb.data(), rgb.size() / 4, w / 2, h / 2, F::RGB}); }},
      {"zero_size", [&] { stream.step({rgb.data(), 0, 0, h, F::RGB}); }},
      {"format", [&] { dflow::parse_pixel_format("nv12"); }},
      {"precision", [&] {
         dflow::Options o;
         o.precision = "fp16";
         dflow::Model other(argv[1], o);
       }},
  };
  for (const auto& [name, run] : cases) {
    try {
      run();
      std::printf("%s: no error\n", name.c_str());
    } catch (const dflow::Error& err) {
      std::printf("%s: %s\n", name.c_str(), err.what());
    }
  }
  const dflow::Result& r = stream.step({rgb.data(), rgb.size(), w, h, F::RGB});  // still streams after errors
  std::printf("after: %zu pixels\n", r.mask.size());
  return 0;
}
