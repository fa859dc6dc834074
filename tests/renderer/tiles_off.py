"""Test helper: the warp without its per-tile z ranges (renderer._kernels.tiles)."""

from renderer import warp


def without_tiles(monkeypatch) -> None:
    """Make ``warp.tile_ranges`` return no tiles for as long as ``monkeypatch`` (a pytest
    MonkeyPatch or one of its contexts) holds: every ray keeps its whole z range."""
    monkeypatch.setattr(warp, "tile_ranges", lambda *a, **k: (warp._NO_TILES, warp._NO_TILES))
