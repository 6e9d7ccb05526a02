// Reading the `dflow` metadata: a small JSON reader, and the metadata entry of an ONNX file read
// from its protobuf encoding (OpenVINO does not expose ONNX metadata_props).
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "dflow/runtime.hpp"

namespace dflow::meta {

struct Json {
  enum class Kind { Null, Bool, Number, String, Array, Object } kind = Kind::Null;
  bool boolean = false;
  double number = 0;
  std::string string;
  std::vector<Json> array;
  std::map<std::string, Json> object;

  const Json* find(const std::string& key) const;
};

// `where` names the file in the error a malformed text raises.
Json parse_json(const std::string& text, const std::string& where);

// The value of the ONNX model's metadata_props entry `key`; empty when there is none.
std::string onnx_metadata(const std::string& path, const std::string& key);

// The dflow metadata as the runtime needs it; every missing or wrong key is an Error naming it.
Metadata from_json(const Json& json, const std::string& path);

}  // namespace dflow::meta
