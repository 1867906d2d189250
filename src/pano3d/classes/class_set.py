"""Named class sets with ids (package data in `pano3d/classes/data/`) and user class files.

Built-in sets (`load_class_set(name)`):
* `scannet20`    - the 20 ScanNet benchmark classes; ids are NYU40 ids; things = the 18 instance classes.
* `scannet200`   - 200 classes; ids are raw ScanNet category ids; `splits` head / common / tail;
                   `in_val` False for the 11 train-only classes; things = all but wall and floor (our choice,
                   mirroring the ScanNet20 instance rule).
* `scannetpp100` - ScanNet++ top-100 semantic classes; ids 0..99 (line order); things = the 84
                   instance classes.
* `scannetpp84`  - the 84 ScanNet++ instance classes; ids are their index in the top-100 list (the ScanNet++
                   instance benchmark encodes `sem * 1000 + inst` with top-100 indices).
* `nyu40`        - NYU40 ids 1..40; things = the 18 ScanNet instance classes (our choice).
* `synth`        - the procedural classes of `pano3d.data.synth.classes.SYNTH_CLASSES`; ids = index (in-memory
                   convention, -1 = ignore).
A user file (`load_class_set("my_classes.txt")`) holds one class name per line (blank lines skipped); ids are
0..K-1 in line order and every class counts as a thing.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from pano3d.errors import UserError

MAX_NAME_LENGTH = 200
BUILTIN_NAMES = ("scannet20", "scannet200", "scannetpp100", "scannetpp84", "nyu40", "synth")


@dataclass(frozen=True)
class ClassSet:
    """names[i] has id ids[i]; thing_mask[i] says whether it has instances; splits map name -> class ids."""

    name: str
    names: tuple[str, ...]
    ids: tuple[int, ...]
    thing_mask: tuple[bool, ...]
    splits: dict[str, tuple[int, ...]] = field(default_factory=dict)
    in_val: tuple[bool, ...] = ()

    def __len__(self) -> int:
        return len(self.names)

    @property
    def thing_ids(self) -> tuple[int, ...]:
        return tuple(i for i, t in zip(self.ids, self.thing_mask) if t)

    @property
    def stuff_ids(self) -> tuple[int, ...]:
        return tuple(i for i, t in zip(self.ids, self.thing_mask) if not t)

    def id_of(self, name: str) -> int:
        try:
            return self.ids[self.names.index(name)]
        except ValueError:
            raise UserError(f"class {name!r} is not in class set {self.name}") from None

    def name_of(self, class_id: int) -> str:
        try:
            return self.names[self.ids.index(class_id)]
        except ValueError:
            raise UserError(f"class id {class_id} is not in class set {self.name}") from None


def _data_text(file_name: str) -> str:
    return resources.files("pano3d.classes").joinpath("data", file_name).read_text(encoding="utf-8")


def _tsv_rows(file_name: str) -> list[list[str]]:
    lines = [line for line in _data_text(file_name).splitlines() if line.strip()]
    return [line.split("\t") for line in lines[1:]]


def _lines(file_name: str) -> list[str]:
    return [line.strip() for line in _data_text(file_name).splitlines() if line.strip()]


def _scannet20() -> ClassSet:
    rows = _tsv_rows("scannet20.tsv")
    return ClassSet("scannet20", tuple(r[1] for r in rows), tuple(int(r[0]) for r in rows),
                    tuple(r[2] == "1" for r in rows))  # fmt: skip


def _scannet200() -> ClassSet:
    rows = _tsv_rows("scannet200.tsv")
    names = tuple(r[1] for r in rows)
    ids = tuple(int(r[0]) for r in rows)
    splits = {s: tuple(int(r[0]) for r in rows if r[2] == s) for s in ("head", "common", "tail")}
    return ClassSet("scannet200", names, ids, tuple(n not in ("wall", "floor") for n in names), splits,
                    tuple(r[3] == "1" for r in rows))  # fmt: skip


def _scannetpp(instance_only: bool) -> ClassSet:
    top100 = _lines("scannetpp_top100.txt")
    instance = set(_lines("scannetpp_instance84.txt"))
    if instance_only:
        kept = [(i, n) for i, n in enumerate(top100) if n in instance]
        return ClassSet(
            "scannetpp84", tuple(n for _, n in kept), tuple(i for i, _ in kept), (True,) * len(kept)
        )
    return ClassSet(
        "scannetpp100", tuple(top100), tuple(range(len(top100))), tuple(n in instance for n in top100)
    )


def _nyu40() -> ClassSet:
    rows = _tsv_rows("nyu40.tsv")
    things = set(_scannet20().thing_ids)
    return ClassSet("nyu40", tuple(r[1] for r in rows), tuple(int(r[0]) for r in rows),
                    tuple(int(r[0]) in things for r in rows))  # fmt: skip


def _synth() -> ClassSet:
    try:
        module = importlib.import_module("pano3d.data.synth.classes")
        entries = module.SYNTH_CLASSES
    except (ImportError, AttributeError) as exc:
        raise UserError(
            f"class set 'synth' needs pano3d.data.synth.classes.SYNTH_CLASSES, not available ({exc}); "
            "use another class set or a class file"
        ) from None
    return ClassSet("synth", tuple(c.name for c in entries), tuple(range(len(entries))),
                    tuple(bool(c.is_thing) for c in entries))  # fmt: skip


def load_class_file(path: str | Path) -> ClassSet:
    """Class set from a text file: one name per line, ids 0..K-1, all things. Validates the content."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise UserError(
            f"class file {path} not found; give a built-in set ({', '.join(BUILTIN_NAMES)}) or a file"
        ) from None
    except OSError as exc:
        raise UserError(f"cannot read class file {path}: {exc.strerror}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise UserError(f"{path}:{line}: not valid UTF-8; save the class file as UTF-8") from None
    names: list[str] = []
    seen: dict[str, int] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        name = line.strip()
        if not name:
            continue
        if len(name) > MAX_NAME_LENGTH:
            raise UserError(
                f"{path}:{number}: class name is {len(name)} characters long (at most {MAX_NAME_LENGTH})"
            )
        if name in seen:
            raise UserError(f"{path}:{number}: duplicate class name {name!r} (first on line {seen[name]})")
        seen[name] = number
        names.append(name)
    if not names:
        raise UserError(f"class file {path} is empty; write one class name per line")
    return ClassSet(path.stem, tuple(names), tuple(range(len(names))), (True,) * len(names))


_BUILTIN = {
    "scannet20": _scannet20,
    "scannet200": _scannet200,
    "scannetpp100": lambda: _scannetpp(False),
    "scannetpp84": lambda: _scannetpp(True),
    "nyu40": _nyu40,
    "synth": _synth,
}


def load_class_set(name_or_path: str | Path) -> ClassSet:
    """A built-in class set by name (see module docstring) or a user class file by path."""
    key = str(name_or_path).lower()
    if key in _BUILTIN:
        return _BUILTIN[key]()
    path = Path(name_or_path)
    if path.suffix == "" and not path.exists():
        raise UserError(
            f"unknown class set {name_or_path!r}; built-in sets: {', '.join(BUILTIN_NAMES)}, or a .txt file"
        )
    return load_class_file(path)
