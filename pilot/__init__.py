"""On-board runtime of the cyber pilot: RC protocols, the mid-level switch and relay, links.

Depends on numpy, pyserial, mcap and onnxruntime only (never torch, never the simulator).
"""
