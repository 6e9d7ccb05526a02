// dflow's C++ streaming runtime: an exported dflow model (.xml or .onnx) run frame by frame on
// OpenVINO, each camera a Stream with its own recurrent state.
//
//     dflow::Model model("dflow_cpu.xml");                           // Options: threads, precision
//     dflow::Stream top = model.stream(), bottom = model.stream();   // one compiled model, two states
//     const dflow::Result& r = top.step({buffer, bytes, 640, 480, dflow::PixelFormat::YUYV});
//     // r.mask: width*height bytes, 1 = target; r.probability: width*height floats in [0, 1]
//     top.reset();                                                    // after a cut: a fresh state
//
// Frames are prepared by the contract in docs/deploy.md ("The preprocessing contract"), which the
// Python Segmenter follows too: YUYV -> RGB as OpenCV's COLOR_YUV2RGB_YUYV, resized to the model's
// size as OpenCV's INTER_AREA on 8-bit RGB, scaled by 1/255; the probabilities resized back to the
// frame's size as OpenCV's INTER_LINEAR, and the mask is probability > threshold.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

namespace dflow {

// Every error the runtime raises; the message names the file, value or size and what would fix it.
class Error : public std::runtime_error {
 public:
  using std::runtime_error::runtime_error;
};

enum class PixelFormat { RGB, BGR, YUYV };

// "rgb", "bgr" or "yuyv" (case-insensitive); anything else is an Error naming the three.
PixelFormat parse_pixel_format(const std::string& name);
const char* pixel_format_name(PixelFormat format);
// Bytes of one frame: width*height*3 for RGB and BGR, width*height*2 for YUYV 4:2:2.
std::size_t frame_bytes(int width, int height, PixelFormat format);

// One camera frame: 8-bit pixels, rows packed without padding, as a V4L2 capture gives them.
struct Frame {
  const std::uint8_t* data = nullptr;
  std::size_t bytes = 0;
  int width = 0;
  int height = 0;
  PixelFormat format = PixelFormat::RGB;
};

// The contract's preparation of one frame alone: packed 8-bit RGB at width x height.
std::vector<std::uint8_t> prepare(const Frame& frame, int width, int height);

struct Options {
  int threads = 0;                 // 0: OpenVINO's choice
  std::string precision = "fp32";  // fp32, bf16 (a CPU with native bf16: AMX, AVX512-BF16), int8 (an int8 file)
  std::string device = "CPU";
};

struct StateSpec {
  std::string input, output;
  std::vector<std::int64_t> shape;
};

// The `dflow` metadata an export carries (an ONNX metadata entry or the IR's rt_info).
struct Metadata {
  std::string mode;  // streaming or single_frame (a window-mode export is refused)
  int width = 0, height = 0;
  float threshold = 0.5f;
  std::string colour_order;  // the network's input channels: rgb
  std::string precision;     // fp32, or int8 for a quantized file
  std::vector<StateSpec> state;
};

// What one step gives, at the frame's size; owned by the Stream and overwritten by its next step.
struct Result {
  int width = 0, height = 0;
  std::vector<std::uint8_t> mask;  // 1 where probability > threshold, else 0
  std::vector<float> probability;
};

class Stream;

// One exported model compiled once; every Stream of it shares the weights.
class Model {
 public:
  explicit Model(const std::string& path, const Options& options = {});
  const Metadata& metadata() const;
  const std::string& path() const;
  const Options& options() const;
  bool stateful() const;  // the state kept inside OpenVINO (a float streaming model)
  Stream stream() const;  // a new stream from a fresh state

  struct Impl;

 private:
  std::shared_ptr<Impl> impl_;
};

// One camera's sequence: its own state, carried from one step to the next.
class Stream {
 public:
  const Result& step(const Frame& frame);
  void reset();                // forget the sequence: the state back to zeros
  const Result& last() const;  // the last step's result

  struct Impl;

 private:
  friend class Model;
  explicit Stream(std::shared_ptr<Impl> impl);
  std::shared_ptr<Impl> impl_;
};

}  // namespace dflow
