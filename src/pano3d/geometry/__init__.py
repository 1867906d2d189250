"""Geometry helpers: pinhole cameras from pointmaps (`cameras`) and point-set alignment (`alignment`)."""
