// dflow-stream: stream raw camera frames through an exported dflow model, write the masks, and
// print the milliseconds per frame (median and p90) and the process's resident memory.
//
//   dflow-stream MODEL --input FRAMES --size WxH [--format yuyv|rgb|bgr] [--masks FILE] [--probs FILE]
//                [--threads N] [--precision fp32|bf16|int8] [--streams N] [--reset-every K] [--repeat R]
//
// FRAMES is a file of frames back to back (the bytes a V4L2 capture gives) or a folder of files of
// one frame each, read in name order. Frame i goes to stream i % N; each stream is reset before
// every K-th of its own frames (K = 0: never). --repeat streams the input R times without a reset.
// --masks writes one byte per pixel (0 or 255), --probs one float32 per pixel, --prepared the
// model-size RGB of each frame, --times the ms of each step (float32); "-" is standard output.
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

#include "dflow/runtime.hpp"

namespace fs = std::filesystem;

namespace {

struct Args {
  std::string model, input, masks, probs, prepared, times, format = "yuyv", precision = "fp32";
  int width = 0, height = 0, threads = 0, streams = 1, reset_every = 0, repeat = 1, rss_every = 1000;
};

const char* kUsage =
    "usage: dflow-stream MODEL --input FRAMES --size WxH [--format yuyv|rgb|bgr] [--masks FILE] [--probs FILE]\n"
    "                    [--prepared FILE] [--times FILE] [--threads N] [--precision fp32|bf16|int8] [--streams N]\n"
    "                    [--reset-every K] [--repeat R] [--rss-every N]\n";

int to_int(const std::string& flag, const std::string& value) {
  try {
    std::size_t used = 0;
    int v = std::stoi(value, &used);
    if (used == value.size()) return v;
  } catch (const std::exception&) {
  }
  throw dflow::Error(flag + " takes a whole number; got '" + value + "'");
}

Args parse(int argc, char** argv) {
  Args a;
  std::vector<std::string> rest(argv + 1, argv + argc);
  for (std::size_t i = 0; i < rest.size(); i++) {
    const std::string& flag = rest[i];
    if (flag == "-h" || flag == "--help") {
      std::cout << kUsage;
      std::exit(0);
    }
    if (flag.rfind("--", 0) != 0) {
      if (!a.model.empty()) throw dflow::Error("one model file; got '" + a.model + "' and '" + flag + "'");
      a.model = flag;
      continue;
    }
    if (i + 1 >= rest.size()) throw dflow::Error(flag + " needs a value");
    const std::string& v = rest[++i];
    if (flag == "--input") a.input = v;
    else if (flag == "--masks") a.masks = v;
    else if (flag == "--probs") a.probs = v;
    else if (flag == "--prepared") a.prepared = v;
    else if (flag == "--times") a.times = v;
    else if (flag == "--format") a.format = v;
    else if (flag == "--precision") a.precision = v;
    else if (flag == "--threads") a.threads = to_int(flag, v);
    else if (flag == "--streams") a.streams = to_int(flag, v);
    else if (flag == "--reset-every") a.reset_every = to_int(flag, v);
    else if (flag == "--repeat") a.repeat = to_int(flag, v);
    else if (flag == "--rss-every") a.rss_every = to_int(flag, v);
    else if (flag == "--size") {
      // parse_size's rule and words (dflow.data.sources), which the Python twin reads it by: digits x digits
      const auto x = v.find('x');
      const bool digits = x != std::string::npos && x > 0 && x + 1 < v.size() &&
                          v.find_first_not_of("0123456789") == x &&
                          v.find_first_not_of("0123456789", x + 1) == std::string::npos;
      try {
        if (digits) a.width = to_int(flag, v.substr(0, x)), a.height = to_int(flag, v.substr(x + 1));
      } catch (const dflow::Error&) {  // a side past an int: parse_size's bound, in its words
        a.width = 0;
      }
      if (!digits || a.width < 1 || a.height < 1)
        throw dflow::Error("--size must be WIDTHxHEIGHT of at least 1x1 and at most 2147483647 a side, " +
                           std::string("e.g. 320x240; got '") + v + "'");
    } else {
      throw dflow::Error("no option " + flag + "\n" + kUsage);
    }
  }
  if (a.model.empty() || a.input.empty() || a.width <= 0 || a.height <= 0)
    throw dflow::Error(std::string("a model, --input and --size are needed\n") + kUsage);
  if (a.streams < 1 || a.reset_every < 0 || a.repeat < 1 || a.rss_every < 1)
    throw dflow::Error("--streams, --repeat and --rss-every are at least 1, --reset-every at least 0");
  return a;
}

// the frames of a file back to back, or of a folder's files in name order
class Source {
 public:
  Source(const std::string& path, std::size_t frame) : frame_(frame) {
    if (fs::is_directory(path)) {
      for (const auto& e : fs::directory_iterator(path))
        if (e.is_regular_file()) files_.push_back(e.path().string());
      std::sort(files_.begin(), files_.end());
      if (files_.empty()) throw dflow::Error(path + " holds no frame files");
      for (const auto& f : files_)
        if (fs::file_size(f) != frame)
          throw dflow::Error(f + " is " + std::to_string(fs::file_size(f)) + " bytes; one frame of the --size and " +
                             "--format given is " + std::to_string(frame));
      count_ = files_.size();
    } else if (fs::is_regular_file(path)) {
      const auto bytes = fs::file_size(path);
      if (bytes == 0 || bytes % frame)
        throw dflow::Error(path + " is " + std::to_string(bytes) + " bytes, not a whole number of " +
                           std::to_string(frame) + "-byte frames of the --size and --format given");
      count_ = bytes / frame;
      file_.open(path, std::ios::binary);
      path_ = path;
    } else {
      throw dflow::Error(path + " does not exist: give a raw frame file or a folder of raw frames");
    }
  }
  std::size_t count() const { return count_; }
  void read(std::size_t i, std::vector<std::uint8_t>& out) {
    out.resize(frame_);
    if (!files_.empty()) {
      std::ifstream in(files_[i], std::ios::binary);
      in.read(reinterpret_cast<char*>(out.data()), static_cast<std::streamsize>(frame_));
      return;
    }
    if (i == 0) file_.clear(), file_.seekg(0);
    file_.read(reinterpret_cast<char*>(out.data()), static_cast<std::streamsize>(frame_));
    if (!file_) throw dflow::Error(path_ + ": short read at frame " + std::to_string(i));
  }

 private:
  std::size_t frame_, count_ = 0;
  std::vector<std::string> files_;
  std::ifstream file_;
  std::string path_;
};

// resident and peak resident memory of this process, in kB (Linux /proc)
std::pair<long, long> memory_kb() {
  std::ifstream in("/proc/self/status");
  std::string line;
  long rss = -1, peak = -1;
  while (std::getline(in, line)) {
    if (line.rfind("VmRSS:", 0) == 0) rss = std::stol(line.substr(6));
    if (line.rfind("VmHWM:", 0) == 0) peak = std::stol(line.substr(6));
  }
  return {rss, peak};
}

std::FILE* open_out(const std::string& path) {
  if (path.empty()) return nullptr;
  if (path == "-") return stdout;
  std::FILE* f = std::fopen(path.c_str(), "wb");
  if (!f) throw dflow::Error(path + " cannot be written; check the folder exists");
  return f;
}

// linear between the two nearest ranks, as numpy's quantile and Python's median take it
double quantile(std::vector<double> v, double q) {
  std::sort(v.begin(), v.end());
  const double at = q * (v.size() - 1);
  const std::size_t below = static_cast<std::size_t>(at), above = std::min(below + 1, v.size() - 1);
  return v[below] + (at - below) * (v[above] - v[below]);
}

}  // namespace

int main(int argc, char** argv) {
  try {
    Args a = parse(argc, argv);
    const dflow::PixelFormat format = dflow::parse_pixel_format(a.format);
    const std::size_t bytes = dflow::frame_bytes(a.width, a.height, format);
    Source source(a.input, bytes);
    dflow::Model model(a.model, {a.threads, a.precision});
    const dflow::Metadata& meta = model.metadata();
    std::vector<dflow::Stream> streams;
    for (int i = 0; i < a.streams; i++) streams.push_back(model.stream());
    std::FILE* masks = open_out(a.masks);
    std::FILE* probs = open_out(a.probs);
    std::FILE* prepared = open_out(a.prepared);
    std::FILE* times = open_out(a.times);
    std::ostream& log = (masks == stdout || probs == stdout || prepared == stdout || times == stdout) ? std::cerr
                                                                                                     : std::cout;
    std::vector<std::uint8_t> frame, mask;
    std::vector<double> ms;
    std::vector<long> rss;
    const std::size_t total = source.count() * a.repeat;
    ms.reserve(total);
    for (std::size_t n = 0; n < total; n++) {
      source.read(n % source.count(), frame);
      dflow::Stream& stream = streams[n % a.streams];
      const std::size_t own = n / a.streams;  // this stream's frame count
      const dflow::Frame f{frame.data(), frame.size(), a.width, a.height, format};
      const auto start = std::chrono::steady_clock::now();
      if (a.reset_every > 0 && own % a.reset_every == 0) stream.reset();
      const dflow::Result& r = stream.step(f);
      const double took = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
      ms.push_back(took);
      if (n % a.rss_every == 0) rss.push_back(memory_kb().first);
      if (times) {
        const float t = static_cast<float>(took);
        std::fwrite(&t, sizeof t, 1, times);
      }
      if (masks) {
        mask.resize(r.mask.size());
        std::transform(r.mask.begin(), r.mask.end(), mask.begin(), [](std::uint8_t m) { return m ? 255 : 0; });
        std::fwrite(mask.data(), 1, mask.size(), masks);
      }
      if (probs) std::fwrite(r.probability.data(), sizeof(float), r.probability.size(), probs);
      if (prepared) {
        auto rgb = dflow::prepare(f, meta.width, meta.height);
        std::fwrite(rgb.data(), 1, rgb.size(), prepared);
      }
    }
    for (std::FILE* f : {masks, probs, prepared, times})
      if (f && f != stdout) std::fclose(f);
    std::fflush(stdout);
    const auto [now, peak] = memory_kb();
    const double median = quantile(ms, 0.5), p90 = quantile(ms, 0.9);
    log << "streamed " << total << " " << a.format << " frames of " << a.width << "x" << a.height << " through "
        << a.model << " (" << meta.width << "x" << meta.height << ", " << model.options().precision << ", "
        << a.streams << (a.streams == 1 ? " stream" : " streams") << "): median " << median << " ms, p90 " << p90
        << " ms per frame; resident memory " << now / 1024.0 << " MiB (peak " << peak / 1024.0 << ")\n";
    log << "{\"frames\": " << total << ", \"median_ms\": " << median << ", \"p90_ms\": " << p90
        << ", \"rss_kb\": " << now << ", \"peak_rss_kb\": " << peak << ", \"precision\": \""
        << model.options().precision << "\", \"stateful\": " << (model.stateful() ? "true" : "false")
        << ", \"rss_kb_every\": [";
    for (std::size_t i = 0; i < rss.size(); i++) log << (i ? ", " : "") << rss[i];
    log << "]}" << std::endl;
    return 0;
  } catch (const dflow::Error& err) {
    std::cerr << "dflow-stream: " << err.what() << "\n";
    return 2;
  } catch (const std::exception& err) {
    std::cerr << "dflow-stream: " << err.what() << "\n";
    return 1;
  }
}
