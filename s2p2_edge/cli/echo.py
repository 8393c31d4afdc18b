"""``s2p2-edge echo``: the reference controller-side subscriber (see cli/serve.py)."""

from .serve import add_echo_parser as add_parser  # noqa: F401
from .serve import run_echo as run  # noqa: F401
