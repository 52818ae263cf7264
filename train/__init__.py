"""Imitation learning: MCAP -> LeRobot conversion, policies, training, evaluation, ONNX export."""
