"""Writers for every file of a prediction's output folder (see docs/outputs.md).

`writer.write_outputs` writes them all atomically; the other modules each handle one format.
"""
