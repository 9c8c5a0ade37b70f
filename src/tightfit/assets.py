"""Where the package's own data lies: the trained networks, shipped as package data."""
from __future__ import annotations

import pathlib
from importlib import resources


def weights_path(*parts: str) -> pathlib.Path:
    """A file of the shipped weights, e.g. weights_path("tracker", "tracknet.pt") (each folder
    has a manifest.json saying how its network was trained)."""
    return pathlib.Path(str(resources.files("tightfit").joinpath("weights", *parts)))
