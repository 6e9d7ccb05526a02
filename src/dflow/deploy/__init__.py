"""Deployment: `Segmenter` (frame by frame, state carried), ONNX export and int8 quantization, the
runtimes that run exports (ONNX Runtime, OpenVINO, the C++ runtime of `runtime/`), and the folds."""
