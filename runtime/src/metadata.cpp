#include "metadata.hpp"

#include <cstdlib>
#include <fstream>
#include <iterator>

namespace dflow::meta {
namespace {

class Parser {
 public:
  Parser(const std::string& text, const std::string& where) : s_(text), where_(where) {}

  Json document() {
    Json value = parse();
    skip();
    if (i_ != s_.size()) fail("text after the end of the JSON value");
    return value;
  }

 private:
  const std::string& s_;
  const std::string& where_;
  std::size_t i_ = 0;

  [[noreturn]] void fail(const std::string& what) const {
    throw Error(where_ + ": its dflow metadata is not valid JSON (" + what + " at character " + std::to_string(i_) +
                "); export the model again with python -m dflow.export");
  }
  void skip() {
    while (i_ < s_.size() && (s_[i_] == ' ' || s_[i_] == '\n' || s_[i_] == '\t' || s_[i_] == '\r')) i_++;
  }
  bool eat(const char* word) {
    std::size_t n = std::char_traits<char>::length(word);
    if (s_.compare(i_, n, word) != 0) return false;
    i_ += n;
    return true;
  }
  std::string text() {
    if (s_[i_] != '"') fail("a string expected");
    std::string out;
    for (i_++; i_ < s_.size() && s_[i_] != '"'; i_++) {
      if (s_[i_] != '\\') {
        out += s_[i_];
        continue;
      }
      if (++i_ >= s_.size()) break;
      switch (s_[i_]) {
        case 'n': out += '\n'; break;
        case 't': out += '\t'; break;
        case 'r': out += '\r'; break;
        case 'b': out += '\b'; break;
        case 'f': out += '\f'; break;
        case 'u': {  // the metadata is ASCII; other code points are kept as '?'
          if (i_ + 4 >= s_.size()) fail("a short \\u escape");
          long code = std::strtol(s_.substr(i_ + 1, 4).c_str(), nullptr, 16);
          out += code < 128 ? static_cast<char>(code) : '?';
          i_ += 4;
          break;
        }
        default: out += s_[i_];
      }
    }
    if (i_ >= s_.size()) fail("an unterminated string");
    i_++;
    return out;
  }
  Json parse() {
    skip();
    if (i_ >= s_.size()) fail("a value expected");
    Json v;
    char c = s_[i_];
    if (c == '{') {
      v.kind = Json::Kind::Object;
      i_++;
      skip();
      if (i_ < s_.size() && s_[i_] == '}') return i_++, v;
      while (true) {
        skip();
        std::string key = text();
        skip();
        if (i_ >= s_.size() || s_[i_++] != ':') fail("':' expected");
        v.object[key] = parse();
        skip();
        if (i_ < s_.size() && s_[i_] == ',') { i_++; continue; }
        if (i_ < s_.size() && s_[i_] == '}') return i_++, v;
        fail("',' or '}' expected");
      }
    }
    if (c == '[') {
      v.kind = Json::Kind::Array;
      i_++;
      skip();
      if (i_ < s_.size() && s_[i_] == ']') return i_++, v;
      while (true) {
        v.array.push_back(parse());
        skip();
        if (i_ < s_.size() && s_[i_] == ',') { i_++; continue; }
        if (i_ < s_.size() && s_[i_] == ']') return i_++, v;
        fail("',' or ']' expected");
      }
    }
    if (c == '"') {
      v.kind = Json::Kind::String;
      v.string = text();
      return v;
    }
    if (eat("true")) { v.kind = Json::Kind::Bool; v.boolean = true; return v; }
    if (eat("false")) { v.kind = Json::Kind::Bool; return v; }
    if (eat("null")) return v;
    char* end = nullptr;
    v.number = std::strtod(s_.c_str() + i_, &end);
    if (end == s_.c_str() + i_) fail("a value expected");
    v.kind = Json::Kind::Number;
    i_ = static_cast<std::size_t>(end - s_.c_str());
    return v;
  }
};

// protobuf wire format: a base-128 varint
bool varint(const std::string& b, std::size_t& i, std::uint64_t& out) {
  out = 0;
  for (int shift = 0; i < b.size() && shift < 64; shift += 7) {
    auto byte = static_cast<std::uint8_t>(b[i++]);
    out |= static_cast<std::uint64_t>(byte & 0x7f) << shift;
    if (!(byte & 0x80)) return true;
  }
  return false;
}

// the length-delimited fields `field` of the message in b[begin, end)
std::vector<std::string> fields(const std::string& b, std::size_t begin, std::size_t end, std::uint64_t field,
                                bool& ok) {
  std::vector<std::string> found;
  std::size_t i = begin;
  while (i < end) {
    std::uint64_t key = 0, n = 0;
    if (!varint(b, i, key)) return ok = false, found;
    switch (key & 7) {
      case 0: if (!varint(b, i, n)) return ok = false, found; break;
      case 1: i += 8; break;
      case 5: i += 4; break;
      case 2:
        if (!varint(b, i, n) || n > end - i) return ok = false, found;
        if ((key >> 3) == field) found.push_back(b.substr(i, n));
        i += n;
        break;
      default: return ok = false, found;
    }
  }
  ok = ok && i == end;
  return found;
}

const Json& need(const Json& json, const std::string& key, Json::Kind kind, const std::string& path) {
  const Json* v = json.find(key);
  if (!v || v->kind != kind)
    throw Error(path + ": its dflow metadata has no valid '" + key +
                "' entry; export the model again with python -m dflow.export");
  return *v;
}

std::string optional_string(const Json& json, const std::string& key, const std::string& fallback) {
  const Json* v = json.find(key);
  return v && v->kind == Json::Kind::String ? v->string : fallback;
}

}  // namespace

const Json* Json::find(const std::string& key) const {
  auto it = object.find(key);
  return it == object.end() ? nullptr : &it->second;
}

Json parse_json(const std::string& text, const std::string& where) { return Parser(text, where).document(); }

std::string onnx_metadata(const std::string& path, const std::string& key) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + " cannot be opened; check the path");
  std::string bytes((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  bool ok = true;
  for (const std::string& entry : fields(bytes, 0, bytes.size(), 14, ok)) {  // ModelProto.metadata_props
    bool entry_ok = true;
    auto keys = fields(entry, 0, entry.size(), 1, entry_ok);  // StringStringEntryProto.key
    if (entry_ok && keys.size() == 1 && keys[0] == key) {
      auto values = fields(entry, 0, entry.size(), 2, entry_ok);
      return values.empty() ? std::string() : values[0];
    }
  }
  if (!ok) throw Error(path + " cannot be read as an ONNX model; export it again with python -m dflow.export");
  return {};
}

Metadata from_json(const Json& json, const std::string& path) {
  if (json.kind != Json::Kind::Object)
    throw Error(path + ": its dflow metadata is not a JSON object; export the model again with python -m dflow.export");
  Metadata m;
  m.mode = need(json, "mode", Json::Kind::String, path).string;
  if (m.mode == "window")
    throw Error(path + " was exported in window mode; the runtime streams: export with --mode streaming");
  if (m.mode != "streaming" && m.mode != "single_frame")
    throw Error(path + ": its dflow metadata names mode '" + m.mode + "'; expected streaming or single_frame");
  const Json& size = need(json, "size", Json::Kind::Array, path);
  if (size.array.size() != 2 || size.array[0].kind != Json::Kind::Number || size.array[1].kind != Json::Kind::Number)
    throw Error(path + ": its dflow metadata 'size' is not [width, height]; export the model again with " +
                "python -m dflow.export");
  m.width = static_cast<int>(size.array[0].number);
  m.height = static_cast<int>(size.array[1].number);
  m.threshold = static_cast<float>(need(json, "threshold", Json::Kind::Number, path).number);
  m.colour_order = "rgb";  // a file with no "input" predates its record: the contract's, as dflow's Python reads it
  if (json.find("input")) {
    const Json& input = need(json, "input", Json::Kind::Object, path);
    m.colour_order = need(input, "colour_order", Json::Kind::String, path).string;
    const std::string layout = need(input, "layout", Json::Kind::String, path).string;
    const std::string resize = need(input, "resize", Json::Kind::String, path).string;
    const double scale = need(input, "scale", Json::Kind::Number, path).number;
    if (m.colour_order != "rgb" || layout != "nchw" || resize != "area" || scale != 255.0)
      throw Error(path + ": its input is " + m.colour_order + ", " + layout + ", " + resize + " resize, 1/" +
                  std::to_string(scale) + "; this runtime prepares rgb, nchw, area resize, 1/255 frames");
    for (const auto& [key, value] : input.object)  // an entry it would not apply is refused, as dflow's Python does
      if (key != "colour_order" && key != "layout" && key != "resize" && key != "scale")
        throw Error(path + ": its input has '" + key + "', which this runtime does not apply: it prepares rgb, " +
                    "nchw, area resize, 1/255 frames; export the model again with python -m dflow.export");
  }
  m.precision = optional_string(json, "precision", "fp32");
  for (const Json& s : need(json, "state", Json::Kind::Array, path).array) {
    StateSpec spec;
    spec.input = need(s, "input", Json::Kind::String, path).string;
    spec.output = need(s, "output", Json::Kind::String, path).string;
    for (const Json& d : need(s, "shape", Json::Kind::Array, path).array)
      spec.shape.push_back(static_cast<std::int64_t>(d.number));
    m.state.push_back(spec);
  }
  return m;
}

}  // namespace dflow::meta
