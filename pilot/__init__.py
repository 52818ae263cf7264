"""On-board runtime of the cyber pilot: RC protocols, the mid-level switch and relay, links.

Depends on numpy, pyserial, mcap, onnxruntime and mypy_extensions only (never torch, never the simulator).
Where a build of the current sources exists, the per-tick cores load compiled (pilot.compiled).
"""

from pilot import compiled as _compiled

_compiled.install()
