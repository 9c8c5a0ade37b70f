"""Geometry: peg profiles, prisms and holes, SE(3) helpers."""
