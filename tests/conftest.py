import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: The real RealSense D415 frames beside a developer's checkout; a user's fresh clone has none.
GMRPD = Path(os.environ.get("S2P2_GMRPD", REPO.parent / "shared" / "data" / "gmrpd"))


@pytest.fixture(scope="session")
def gmrpd() -> Path:
    if not (GMRPD / "camera.json").is_file():
        pytest.skip(f"real GMRPD frames not found at {GMRPD} (set S2P2_GMRPD to use them)")
    return GMRPD


@pytest.fixture
def controller():
    """A controller-side zenoh peer listening on a free loopback port (see zenoh_peer.py)."""
    pytest.importorskip("zenoh")
    from zenoh_peer import Controller, free_port

    port = free_port()
    c = Controller(port)
    c.port = port
    yield c
    c.close()
