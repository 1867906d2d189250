"""`pano3d train CONFIG.yaml [--resume] [--device D] [key=value ...]`.

Multi-process / multi-node: `torchrun --nproc_per_node K -m pano3d train CONFIG.yaml`.
"""

from __future__ import annotations

import argparse
import os
import sys

# start-up time: the pano3d modules a verb needs (torch, the model, the exporters) are imported
# inside the functions that run it, so `pano3d --help` and the other verbs stay fast.

HELP = "train a model from a YAML recipe (resumable; torchrun for several processes)"


class _IntermixedArguments:
    """Lets `key=value` overrides come before or after the flags (`CONFIG --resume steps=5`).

    Plain argparse stops filling positionals at the first flag; intermixed parsing does not.
    `parse_known_intermixed_args` calls `parse_known_args` itself, hence the re-entry guard.
    """

    _parsing_intermixed = False

    def parse_known_args(self, args=None, namespace=None):
        if self._parsing_intermixed:
            return super().parse_known_args(args, namespace)
        self._parsing_intermixed = True
        try:
            return self.parse_known_intermixed_args(args, namespace)
        finally:
            self._parsing_intermixed = False


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.__class__ = type("TrainArgumentParser", (_IntermixedArguments, type(parser)), {})
    parser.add_argument("config", help="YAML / JSON training recipe (see configs/ and docs/training.md)")
    parser.add_argument("overrides", nargs="*", metavar="key=value",
                        help="config overrides, e.g. steps=200 optim.lr=3e-4 run_dir=runs/x")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in run_dir from its newest checkpoint, exactly")
    parser.add_argument("--device", default=None, help="cpu, cuda, cuda:<i> or auto (overrides 'device')")
    parser.add_argument("--run-dir", default=None, help="output folder (overrides 'run_dir')")


def run(args: argparse.Namespace) -> int:
    from pano3d.cli.checks import existing

    existing(args.config, "config file")  # before torch is imported (start-up time)
    from pano3d.config import apply_overrides, load_config
    from pano3d.train.config import TrainConfig
    from pano3d.train.trainer import Trainer

    cfg = load_config(TrainConfig, args.config)
    overrides = list(args.overrides)
    if args.device is not None:
        overrides.append(f"device={args.device}")
    if args.run_dir is not None:
        overrides.append(f"run_dir={args.run_dir}")
    if overrides:
        cfg = apply_overrides(cfg, overrides)
    from pano3d.train.stop import TrainingStopped

    try:
        result = Trainer(cfg, resume=args.resume).fit()
    except TrainingStopped as stopped:
        if int(os.environ.get("RANK", "0")) == 0:
            sys.stderr.write(f"pano3d train: {stopped}\n")
        return 128 + (15 if stopped.signal_name == "SIGTERM" else 2)
    if result.export_path is not None and int(os.environ.get("RANK", "0")) == 0:
        metrics = ", ".join(f"{k} {v:.4g}" for k, v in result.eval_metrics.items())
        print(f"trained {result.state.step} steps ({result.precision}); model: {result.export_path}"
              + (f"; eval: {metrics}" if metrics else ""))
    return 0
