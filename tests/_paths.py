"""Where the tests find things: the checkout and the shared KITTI material laid beside it (`../shared`)."""
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
