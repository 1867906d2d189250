"""Run-time choices that depend on the machine: precision and CPU linear kernels, by measurement.

Below both `pano3d.train` and `pano3d.inference`; imports only `pano3d.layers`, `pano3d.errors`
and `pano3d.utils`.
"""
