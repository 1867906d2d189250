"""Resident memory and end-to-end speed of `predict --stream` against the number of frames.

Frames are generated on the fly (smooth random images, never all in memory), or decoded from a
video (`--video`, looped until `--frames`: decoded again every loop, never all in memory), and fed
to `pano3d.inference.streaming.predict_stream_to_folder` with a random-weight `Pano3D` preset or a
model (`--model`, e.g. the shipped pano3d-synth-small); the RSS is read from /proc after every
chunk, the peak over the whole run (exports included) from getrusage. The growth per frame after
the keyframe pass is fitted over the second half of the run (MB per frame).

    python benchmarks/streaming_memory.py --preset small --frames 1000 --size 160 \
        -o benchmarks/results/streaming_memory.json --plot docs/images/perf_streaming_rss.png
    python benchmarks/streaming_memory.py --model pano3d-synth-small --video cartoon_horse.mp4 \
        --frames 1000 -o benchmarks/results/streaming_video.json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def synthetic_frame(index: int, size: int) -> tuple[str, np.ndarray]:
    """Frame `index`: smooth random RGB (bilinear-upsampled noise seeded by the index)."""
    rng = np.random.default_rng(index)
    coarse = torch.from_numpy(rng.random((1, 3, 8, 8), dtype=np.float32))
    image = torch.nn.functional.interpolate(coarse, size=(size, size), mode="bilinear", align_corners=False)
    return f"{index:06d}", (image[0].permute(1, 2, 0).numpy() * 255).astype(np.uint8)


def synthetic_frames(num: int, size: int):
    """The frames 0 .. num - 1, generated one at a time."""
    return (synthetic_frame(i, size) for i in range(num))


class IndexedSynthetic:
    """Random access to the same synthetic frames (for the keyframes), regenerated on demand."""

    def __init__(self, num: int, size: int) -> None:
        self.num, self.size = num, size

    def __len__(self) -> int:
        return self.num

    def __getitem__(self, index: int):
        return synthetic_frame(index, self.size)

    def __iter__(self):
        return synthetic_frames(self.num, self.size)


class LoopedVideo:
    """The frames of a video, looped until `num` frames (names l<loop>_<frame>), decoded lazily."""

    def __init__(self, path: str, num: int) -> None:
        from pano3d.inference.stream_sources import VideoFrames

        self.video, self.num = VideoFrames(path), num
        self.per_loop = len(self.video)
        self.notes = self.video.notes

    def __len__(self) -> int:
        return self.num

    def __iter__(self):
        done = 0
        for loop in range(-(-self.num // self.per_loop)):
            for name, image in self.video:
                if done == self.num:
                    return
                done += 1
                yield f"l{loop}_{name}", image

    def frames_at(self, indices: list[int]):
        wanted = set(indices)
        return [item for i, item in enumerate(self) if i in wanted]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="small", help="random-weight preset (without --model)")
    parser.add_argument("--model", help="a model name or folder instead of a random preset")
    parser.add_argument("--video", help="frames from this video, looped to --frames")
    parser.add_argument("--frames", type=int, default=1000)
    parser.add_argument(
        "--size", type=int, default=160, help="synthetic frame side (and the preset's resolution)"
    )
    parser.add_argument(
        "--resolution",
        type=int,
        help="backbone resolution (default: --size for a preset, the model's own with --model)",
    )
    parser.add_argument("--keyframes", type=int, default=20)
    parser.add_argument("--chunk", type=int, default=8)
    parser.add_argument("--precision", default="fp32")
    parser.add_argument("--no-npz", action="store_true")
    parser.add_argument("--out-dir", default=None, help="where the prediction goes (default: a temp folder)")
    parser.add_argument("--keep", action="store_true", help="keep the prediction folder")
    parser.add_argument("-o", "--output", default="benchmarks/results/streaming_memory.json")
    parser.add_argument("--plot", default=None, help="PNG path for the RSS vs frames plot")
    args = parser.parse_args()

    from pano3d.inference.loading import load_model
    from pano3d.inference.options import PredictOptions, StreamOptions
    from pano3d.inference.streaming import current_rss_mb, predict_stream_to_folder
    from pano3d.model import Pano3D
    from pano3d.model.config import pano3d_preset
    from pano3d.utils.machine import machine_info

    torch.manual_seed(0)
    rss_start = current_rss_mb()
    model = load_model(args.model) if args.model else Pano3D(pano3d_preset(args.preset)).eval()
    rss_model = current_rss_mb()
    root = Path(args.out_dir) if args.out_dir else Path(tempfile.mkdtemp(prefix="pano3d_stream_"))
    out = root / "prediction"
    trace: list[tuple[int, float, float]] = []
    start = time.perf_counter()

    def on_chunk(done: int, rss: float) -> None:
        trace.append((done, rss, time.perf_counter() - start))
        if done % 100 < args.chunk:
            print(f"  {done:>6} frames  RSS {rss:8.1f} MiB  {time.perf_counter() - start:7.1f} s", flush=True)

    resolution = args.resolution or (None if args.model else args.size)
    predict = PredictOptions(
        keyframes=args.keyframes, render_chunk=args.chunk, resolution=resolution, precision=args.precision,
        progress=False,
    )  # fmt: skip
    options = StreamOptions(predict=predict, write_npz=not args.no_npz, on_chunk=on_chunk)
    source = LoopedVideo(args.video, args.frames) if args.video else IndexedSynthetic(args.frames, args.size)
    summary = predict_stream_to_folder(model, source, out, options).meta
    seconds = time.perf_counter() - start
    frames = np.array([t[0] for t in trace], float)
    rss = np.array([t[1] for t in trace], float)
    half = frames >= frames[-1] / 2
    slope = float(np.polyfit(frames[half], rss[half], 1)[0]) if half.sum() >= 2 else float("nan")
    disk_mb = sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 2**20
    result = {
        "machine": machine_info(),
        "preset": None if args.model else args.preset,
        "model": args.model,
        "video": Path(args.video).name if args.video else None,
        "frames": args.frames,
        "size": list(summary.size),
        "chunk": args.chunk,
        "keyframes": len(summary.keyframes or []),
        "precision": args.precision,
        "rss_start_mb": rss_start,
        "rss_after_model_mb": rss_model,
        "peak_rss_mb_whole_run": summary.peak_rss_mb,
        "peak_rss_mb_while_streaming": float(rss.max()),
        "rss_growth_mb_per_frame_second_half": slope,
        "seconds_end_to_end": seconds,
        "frames_per_s_end_to_end": args.frames / seconds,
        "points_written": summary.num_points,
        "disk_mb": disk_mb,
        "load_average_after": os.getloadavg(),
        "trace": [{"frames": f, "rss_mb": r, "seconds": s} for f, r, s in trace],
    }
    print(
        f"{args.model or args.preset} {args.frames} frames {summary.size[1]}x{summary.size[0]}: "
        f"peak RSS {summary.peak_rss_mb:.0f} MiB whole run, {rss.max():.0f} MiB while streaming (model "
        f"built: {rss_model:.0f} MiB), growth {slope * 1024:.1f} KiB/frame over the second half, "
        f"{result['frames_per_s_end_to_end']:.2f} frames/s end to end, "
        f"{disk_mb:.0f} MiB written, load {os.getloadavg()}"
    )
    path = Path(args.output)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1) + "\n")
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(frames, rss, label="RSS after each chunk")
        ax.axhline(rss_model, color="gray", ls="--", lw=1, label="after building the model")
        ax.set_xlabel("frames processed")
        ax.set_ylabel("RSS (MiB)")
        ax.set_ylim(0, max(rss.max(), rss_model) * 1.15)
        ax.set_title(
            f"streaming, {args.model or args.preset + ' preset'}, {summary.size[1]}x{summary.size[0]}, "
            f"chunk {args.chunk}"
        )
        ax.legend(loc="lower right")
        fig.tight_layout()
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(args.plot, dpi=110)
    if not args.keep:
        shutil.rmtree(root if not args.out_dir else out, ignore_errors=True)


if __name__ == "__main__":
    main()
