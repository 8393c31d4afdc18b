"""s2p2-edge: self-supervised goal-directed local path planning for robotic wheelchairs (runtime, no torch)."""

__version__ = "0.1.0"
