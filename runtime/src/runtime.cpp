#include "dflow/runtime.hpp"

#include <algorithm>
#include <array>
#include <cctype>
#include <cmath>
#include <filesystem>
#include <map>
#include <openvino/openvino.hpp>
#include <openvino/pass/make_stateful.hpp>
#include <openvino/pass/manager.hpp>
#include <sstream>

#include "image.hpp"
#include "metadata.hpp"

namespace dflow {
namespace {

using Shapes = std::map<std::string, std::vector<std::int64_t>>;

std::string show(const Shapes& shapes) {
  if (shapes.empty()) return "none";
  std::ostringstream out;
  bool first = true;
  for (const auto& [name, shape] : shapes) {
    out << (first ? "" : ", ") << name << " (";
    for (std::size_t i = 0; i < shape.size(); i++) out << (i ? ", " : "") << shape[i];
    out << (shape.size() == 1 ? ",)" : ")");
    first = false;
  }
  return out.str();
}

template <class Ports>
Shapes shapes_of(const Ports& ports) {
  Shapes found;
  for (const auto& port : ports) {
    std::vector<std::int64_t> dims;
    const ov::PartialShape shape = port.get_partial_shape();
    for (const auto& d : shape) dims.push_back(d.is_static() ? d.get_length() : -1);
    found[port.get_any_name()] = dims;
  }
  return found;
}

// the inputs and outputs the metadata declares, as the Python engines check them
void check_contract(const std::string& path, const Metadata& m, const Shapes& inputs, const Shapes& outputs) {
  Shapes want_in{{"frame", {1, 3, m.height, m.width}}}, want_out{{"logits", {1, 1, m.height, m.width}}};
  for (const StateSpec& s : m.state) {
    want_in[s.input] = s.shape;
    want_out[s.output] = s.shape;
  }
  for (const auto& [kind, want, found] : {std::tuple{"inputs", &want_in, &inputs}, {"outputs", &want_out, &outputs}})
    if (*want != *found)
      throw Error(path + ": its " + kind + " do not match its dflow metadata: expected " + show(*want) + "; found " +
                  show(*found) + ". Export the model again with python -m dflow.export");
}

// OpenVINO's reason in one line, as the Python engines name it: its last line (those above give source locations)
std::string reason(const std::exception& err) {
  std::istringstream lines(err.what());
  std::string line, last;
  const char* blank = " \t\r\f\v";
  while (std::getline(lines, line)) {
    const std::size_t begin = line.find_first_not_of(blank);
    if (begin != std::string::npos) last = line.substr(begin, line.find_last_not_of(blank) + 1 - begin);
  }
  return last.substr(0, 200);
}

std::string read_metadata(const std::shared_ptr<ov::Model>& model, const std::string& path, bool ir) {
  if (ir) {
    if (!model->has_rt_info("dflow")) return {};
    return model->get_rt_info<std::string>("dflow");
  }
  return meta::onnx_metadata(path, "dflow");
}

}  // namespace

PixelFormat parse_pixel_format(const std::string& name) {
  std::string lower(name);
  std::transform(lower.begin(), lower.end(), lower.begin(), [](unsigned char c) { return std::tolower(c); });
  if (lower == "rgb") return PixelFormat::RGB;
  if (lower == "bgr") return PixelFormat::BGR;
  if (lower == "yuyv") return PixelFormat::YUYV;
  throw Error("pixel format '" + name + "' is not one of rgb, bgr, yuyv");
}

const char* pixel_format_name(PixelFormat format) {
  switch (format) {
    case PixelFormat::RGB: return "RGB";
    case PixelFormat::BGR: return "BGR";
    default: return "YUYV";
  }
}

std::size_t frame_bytes(int width, int height, PixelFormat format) {
  return static_cast<std::size_t>(width) * height * (format == PixelFormat::YUYV ? 2 : 3);
}

std::vector<std::uint8_t> prepare(const Frame& f, int width, int height) {
  if (!f.data) throw Error("a frame's data is null");
  if (f.bytes != frame_bytes(f.width, f.height, f.format) || (f.format == PixelFormat::YUYV && f.width % 2))
    throw Error("a frame's bytes do not match its size and format");
  if (width > f.width || height > f.height) throw Error("prepare shrinks a frame; the size asked is larger");
  std::vector<std::uint8_t> rgb(f.data, f.data + f.bytes), out(static_cast<std::size_t>(width) * height * 3);
  if (f.format != PixelFormat::RGB) {
    rgb.resize(frame_bytes(f.width, f.height, PixelFormat::RGB));
    if (f.format == PixelFormat::YUYV) image::yuyv_to_rgb(f.data, f.width, f.height, rgb.data());
    else image::bgr_to_rgb(f.data, f.width, f.height, rgb.data());
  }
  image::AreaResize(f.width, f.height, width, height)(rgb.data(), out.data());
  return out;
}

struct Model::Impl {
  std::string path;
  Options options;
  Metadata meta;
  bool stateful = false;
  ov::Core core;
  ov::CompiledModel compiled;
};

Model::Model(const std::string& path, const Options& options) : impl_(std::make_shared<Impl>()) {
  Impl& m = *impl_;
  m.path = path;
  m.options = options;
  std::string suffix = std::filesystem::path(path).extension().string();
  // any case, as the Python engines take it: a camera's file system may upper-case names
  std::transform(suffix.begin(), suffix.end(), suffix.begin(), [](unsigned char c) { return std::tolower(c); });
  if (suffix != ".xml" && suffix != ".onnx")
    throw Error(path + " is not an exported model: give the .xml or .onnx that python -m dflow.export writes");
  if (!std::filesystem::is_regular_file(path))
    throw Error(path + " does not exist; write it with python -m dflow.export");
  std::shared_ptr<ov::Model> model;
  try {
    model = m.core.read_model(path);
  } catch (const std::exception& err) {
    throw Error(path + " cannot be read by OpenVINO (" + reason(err) + "); export it again with python -m dflow.export");
  }
  const std::string text = read_metadata(model, path, suffix == ".xml");
  if (text.empty())
    throw Error(path + " has no dflow metadata; export it with python -m dflow.export" +
                (suffix == ".xml" ? std::string(" --engine openvino") : std::string()));
  m.meta = meta::from_json(meta::parse_json(text, path), path);
  check_contract(path, m.meta, shapes_of(model->inputs()), shapes_of(model->outputs()));

  std::string precision = options.precision;
  if (precision != "fp32" && precision != "bf16" && precision != "int8")
    throw Error("precision '" + precision + "' is not one of fp32, bf16, int8 (int8 runs an int8 file)");
  if (precision == "int8" && m.meta.precision != "int8")
    throw Error(path + " is an fp32 export; int8 runs an int8 file, written by python -m dflow.export <ckpt> --int8 " +
                "--calibration train");
  if (m.meta.precision == "int8") precision = "int8";  // an int8 file runs int8 whatever is asked
  if (precision == "bf16") {
    auto caps = m.core.get_property(options.device, ov::device::capabilities);
    if (std::find(caps.begin(), caps.end(), ov::device::capability::BF16) == caps.end())
      throw Error("precision bf16 needs a CPU with native bf16 (AMX or AVX512-BF16), which " + options.device +
                  " lacks; run fp32");
  }
  m.options.precision = precision;
  m.stateful = m.meta.mode == "streaming" && !m.meta.state.empty() && precision != "int8";
  if (m.stateful) {  // each state pair becomes an OpenVINO variable: the state stays inside the runtime
    std::map<std::string, std::string> pairs;
    for (const StateSpec& s : m.meta.state) pairs[s.input] = s.output;
    ov::pass::Manager manager;
    manager.register_pass<ov::pass::MakeStateful>(pairs);
    manager.run_passes(model);
  }
  ov::AnyMap config{ov::hint::performance_mode(ov::hint::PerformanceMode::LATENCY),
                    ov::hint::inference_precision(precision == "bf16" ? ov::element::bf16 : ov::element::f32)};
  if (options.threads > 0) config.emplace(ov::inference_num_threads(options.threads));
  try {
    m.compiled = m.core.compile_model(model, options.device, config);
  } catch (const std::exception& err) {
    throw Error(path + " cannot be compiled for " + options.device + ": " + reason(err));
  }
}

const Metadata& Model::metadata() const { return impl_->meta; }
const std::string& Model::path() const { return impl_->path; }
const Options& Model::options() const { return impl_->options; }
bool Model::stateful() const { return impl_->stateful; }

struct Stream::Impl {
  std::shared_ptr<Model::Impl> model;
  ov::InferRequest request;
  ov::Tensor input, logits;  // the request's own tensors, looked up once
  std::vector<ov::Tensor> state_in, state_out;
  std::vector<std::uint8_t> rgb, small;
  std::vector<float> prob;
  std::unique_ptr<image::AreaResize> area;
  std::unique_ptr<image::LinearResize> linear;
  int linear_w = 0, linear_h = 0;
  Result result;

  void reset() {
    if (model->stateful) {
      request.reset_state();
      return;
    }
    for (ov::Tensor& t : state_in) std::fill_n(t.data<float>(), t.get_size(), 0.f);
  }

  void check(const Frame& f) const {
    const Metadata& m = model->meta;
    const std::string fmt = pixel_format_name(f.format);
    if (f.width <= 0 || f.height <= 0)
      throw Error("a frame's size must be positive; got " + std::to_string(f.width) + "x" + std::to_string(f.height));
    if (!f.data) throw Error("a frame's data is null: pass the camera buffer of the " + fmt + " frame");
    if (f.format == PixelFormat::YUYV && f.width % 2)
      throw Error("a YUYV frame's width must be even (a U and V per pixel pair); got " + std::to_string(f.width));
    const std::size_t want = frame_bytes(f.width, f.height, f.format);
    if (f.bytes != want)
      throw Error("a " + std::to_string(f.width) + "x" + std::to_string(f.height) + " " + fmt + " frame is " +
                  std::to_string(want) + " bytes; got " + std::to_string(f.bytes));
    if (f.width < m.width || f.height < m.height)
      throw Error("the frame (" + std::to_string(f.width) + "x" + std::to_string(f.height) +
                  ") is smaller than the model's " + std::to_string(m.width) + "x" + std::to_string(m.height) +
                  "; export the model at the camera's size or smaller (python -m dflow.export --size WxH)");
  }

  const Result& step(const Frame& f) {
    check(f);
    const Metadata& m = model->meta;
    const std::size_t pixels = static_cast<std::size_t>(f.width) * f.height;
    const std::uint8_t* rgb_frame = f.data;
    if (f.format != PixelFormat::RGB) {
      rgb.resize(pixels * 3);
      if (f.format == PixelFormat::YUYV) image::yuyv_to_rgb(f.data, f.width, f.height, rgb.data());
      else image::bgr_to_rgb(f.data, f.width, f.height, rgb.data());
      rgb_frame = rgb.data();
    }
    const std::size_t plane = static_cast<std::size_t>(m.width) * m.height;
    if (!area || area->src_width() != f.width || area->src_height() != f.height)
      area = std::make_unique<image::AreaResize>(f.width, f.height, m.width, m.height);
    small.resize(plane * 3);
    (*area)(rgb_frame, small.data());

    static const std::array<float, 256> scaled = [] {  // byte / 255 in float, as the contract divides
      std::array<float, 256> t{};
      for (int i = 0; i < 256; i++) t[i] = static_cast<float>(i) / 255.f;
      return t;
    }();
    float* x = input.data<float>();
    for (std::size_t i = 0; i < plane; i++)
      for (int c = 0; c < 3; c++) x[c * plane + i] = scaled[small[3 * i + c]];
    request.infer();
    // an explicit state (an int8 file): each state_out becomes the next state_in
    for (std::size_t k = 0; k < state_in.size(); k++) state_out[k].copy_to(state_in[k]);

    const float* y = logits.data<const float>();
    prob.resize(plane);
    for (std::size_t i = 0; i < plane; i++) prob[i] = 1.f / (1.f + std::exp(-y[i]));
    result.width = f.width;
    result.height = f.height;
    result.probability.resize(pixels);
    if (f.width == m.width && f.height == m.height) {
      std::copy(prob.begin(), prob.end(), result.probability.begin());
    } else {
      if (!linear || linear_w != f.width || linear_h != f.height) {
        linear = std::make_unique<image::LinearResize>(m.width, m.height, f.width, f.height);
        linear_w = f.width;
        linear_h = f.height;
      }
      (*linear)(prob.data(), result.probability.data());
    }
    result.mask.resize(pixels);
    for (std::size_t i = 0; i < pixels; i++) result.mask[i] = result.probability[i] > m.threshold;
    return result;
  }
};

Stream Model::stream() const {
  auto s = std::make_shared<Stream::Impl>();
  s->model = impl_;
  s->request = impl_->compiled.create_infer_request();
  s->input = s->request.get_tensor("frame");
  s->logits = s->request.get_tensor("logits");
  if (!impl_->stateful)
    for (const StateSpec& spec : impl_->meta.state) {
      s->state_in.push_back(s->request.get_tensor(spec.input));
      s->state_out.push_back(s->request.get_tensor(spec.output));
    }
  s->reset();
  return Stream(s);
}

Stream::Stream(std::shared_ptr<Impl> impl) : impl_(std::move(impl)) {}
const Result& Stream::step(const Frame& frame) { return impl_->step(frame); }
void Stream::reset() { impl_->reset(); }
const Result& Stream::last() const { return impl_->result; }

}  // namespace dflow
