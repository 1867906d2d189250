"""`RefineReport`: what `--refine` did, for the console and `predictions.npz`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass
class RefineReport:
    """status: "refined" (the refined cameras are used) or "kept" (the model's cameras are kept:
    `reason` says why). method: "bundle adjustment" (from the model's cameras) or "incremental
    mapping" (cameras rebuilt from the matches, then Sim(3)-registered to the model's depth).
    Errors are mean reprojection errors in pixels over the tracks' observations, before (the model's
    cameras, points triangulated on them) and after. unregistered: names of frames that keep the
    model's pose (Sim(3)-aligned with the rest). focal_change: refined / model focal, per frame.
    focal_prior: the focal (pixels of the prediction) the incremental mapper started from
    (`pano3d.refine.mapping.focal_priors`)."""

    status: str = "kept"
    reason: str = ""
    matcher: str = ""
    method: str = ""
    frames: int = 0
    registered: int = 0
    unregistered: list[str] = field(default_factory=list)
    pairs: int = 0
    matches: int = 0
    inliers: int = 0
    tracks: int = 0
    observations: int = 0
    error_before: float = float("nan")
    error_after: float = float("nan")
    focal_change: list[float] = field(default_factory=list)
    focal_prior: float = float("nan")
    seconds: float = 0.0

    @property
    def refined(self) -> bool:
        return self.status == "refined"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RefineReport:
        known = {k: v for k, v in data.items() if k in cls.__dataclass_fields__}
        return cls(**known)

    def summary(self) -> str:
        """One line for the console and the prediction's notes (starts with "refine:")."""
        if not self.refined:
            return f"refine: kept the model's cameras ({self.reason})"
        line = (
            f"refine: {self.registered}/{self.frames} frames registered by {self.method} "
            f"({self.matcher}: {self.matches:,} matches, {self.inliers:,} inliers in {self.pairs} pairs, "
            f"{self.tracks:,} tracks); reprojection error {self.error_before:.2f} -> "
            f"{self.error_after:.2f} px; {self.seconds:.1f} s"
        )
        if self.unregistered:
            line += f"; not registered (model pose kept): {', '.join(self.unregistered)}"
        return line
