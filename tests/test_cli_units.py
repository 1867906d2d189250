"""One unit for every printed metric: `pano3d demo` and `pano3d eval` both print percentages, labelled."""

from __future__ import annotations

import argparse
import json

from pano3d.cli import demo
from pano3d.cli import eval as eval_cli
from pano3d.eval.report import format_table

REPORT = {
    "protocols": ["iggt"],
    "scenes": {},
    "aggregate": {"iggt": {"depth_abs_rel": 19.62, "miou2d": 0.4163}, "unite": {"miou3d": 0.25}},
}


def test_demo_and_eval_print_depth_abs_rel_in_the_same_labelled_unit(tmp_path, capsys):
    (tmp_path / "metrics.json").write_text(json.dumps(REPORT))
    demo._print_summary(tmp_path, "demo_0000", 1.0)
    demo_rows = {line[:32].strip(): line[32:].strip() for line in capsys.readouterr().out.splitlines()}
    assert demo_rows["per-view depth AbsRel"] == "19.6 %"  # stored in percent, printed in percent
    assert demo_rows["2D mIoU"] == "41.6 %" and demo_rows["mesh mIoU3D (UNITE)"] == "25.0 %"

    args = argparse.Namespace(quiet=False, output=None)
    eval_cli._emit(REPORT, format_table(REPORT), args, units=True)
    printed = capsys.readouterr().out
    assert printed.splitlines()[0] == eval_cli.UNITS and "depth_abs_rel" in eval_cli.UNITS
    assert "values in %" in eval_cli.UNITS
    assert "19.62" in printed and "41.63" in printed  # the same numbers, the same unit as the demo
