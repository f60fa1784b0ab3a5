"""The board: the C firmware's build and code generation, its ctypes bridge, the float32 loops,
the stand-in board node, and the conformance suite any board must pass."""
