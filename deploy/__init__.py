"""ONNX policy runtime with guard and PID fallback; on-board service files."""
