"""The versioned class list of the procedural scenes (`pano3d synth`).

Names are plain English nouns so they can be used directly as text prompts. The index of an entry
in `SYNTH_CLASSES` is its semantic id everywhere in memory (sample dicts, `SceneData`); on disk the
label PNGs and the mesh store `index + 1` so that 0 means "unlabelled", as in ScanNet.
Bump `CLASS_SET_VERSION` whenever an entry is added, removed, renamed or reordered.
"""

from __future__ import annotations

from dataclasses import dataclass

CLASS_SET_VERSION = "synth-classes-v1"


@dataclass(frozen=True)
class SynthClass:
    name: str
    is_thing: bool


SYNTH_CLASSES: tuple[SynthClass, ...] = (
    SynthClass("wall", False),
    SynthClass("floor", False),
    SynthClass("ceiling", False),
    SynthClass("window", False),
    SynthClass("door", False),
    SynthClass("rug", False),
    SynthClass("chair", True),
    SynthClass("table", True),
    SynthClass("sofa", True),
    SynthClass("bed", True),
    SynthClass("cabinet", True),
    SynthClass("shelf", True),
    SynthClass("lamp", True),
    SynthClass("box", True),
    SynthClass("monitor", True),
    SynthClass("plant", True),
    SynthClass("toilet", True),
    SynthClass("sink", True),
)

CLASS_NAMES: tuple[str, ...] = tuple(c.name for c in SYNTH_CLASSES)
THING_CLASSES: tuple[bool, ...] = tuple(c.is_thing for c in SYNTH_CLASSES)


def class_id(name: str) -> int:
    """Index of the class called `name` in `SYNTH_CLASSES` (KeyError if unknown)."""
    try:
        return CLASS_NAMES.index(name)
    except ValueError:
        raise KeyError(f"unknown synth class {name!r}; known: {', '.join(CLASS_NAMES)}") from None
