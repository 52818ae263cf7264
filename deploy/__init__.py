"""ONNX policy runtime with guard and PID fallback; on-board service files.

- contract.py     the observation/action contract a model carries in its ONNX metadata
- runtime.py      OnnxPolicy: load + check a model, per-tick inputs, history, image (onnxruntime)
- guard.py        Guard (per-tick checks) and GuardedController: policy -> PID -> human
- cyber_pilot.py  build_cyber_pilot (the one call of `sim`/`fly`), aux selector, shadow mode
- cli.py          `cyberpilot policy check|synth`
- synthetic.py    small ONNX policies built without torch (tests, benches; needs onnx)
- systemd/, udev/, JETSON.md   the on-board install

No module here imports torch (the on-board install has none).
"""
