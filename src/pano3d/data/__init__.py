"""Data: the sample dict (`sample`), scene-folder files (`io`), the reader of `pano3d synth` folders
(`reader`), the sequence sampler (`sampler`), transforms (`transforms`), the training dataset
(`dataset`), procedural scenes (`synth`) and real-dataset readers (`real`).
See docs/data_format.md. Submodules are imported explicitly, so `pano3d synth` workers do not load torch.
"""
