"""Deployment: `Segmenter` (frame by frame, state carried), ONNX export and its runtime, and the
frame sources (video files, image folders, cameras) that `dflow.predict` reads."""
