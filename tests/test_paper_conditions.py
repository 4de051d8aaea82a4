"""The paper's conditions reproduce its Table 1 (studies/settings/paper.yaml).

Under the paper's conditions (drive 'paper': a near-ideal velocity-controlled base; the LESO fed
the computed v; no delay; the robot at rest behind a person who steps in place) the paper's gains
must do at least as well as the paper reports on the generated scenarios: mean |e_x|, |e_y|
within 1.5x of the paper's 0.28 / 0.50 cm and max within 2x of 1.39 / 1.73 cm (Wang, Yuan et
al., Table 1, proposed controller), every walk stable. The check values are the paper's.

What reproduces is the comparison, checked from both sides: the proposed controller cuts the
PID baseline's mean errors by the paper's 84.36 % / 85.42 % (x / y, section 5) within 10 points.
The absolute errors are smaller than the paper's (smoother generated walks: the error scales with
the person's acceleration), but not vanishingly so: at least 1/20 of the paper's means, so a loop
that cheats (zero error) fails.
"""

from __future__ import annotations

import json
from pathlib import Path

from mrba_tune.cli import main
from mrba_tune.ident.synthetic import reference_model

ROOT = Path(__file__).resolve().parents[1]
PAPER_TABLE_1_PROPOSED_CM = {"mean": (0.28, 0.50), "max": (1.39, 1.73)}
#: Reduction of the mean absolute errors, proposed against PID (paper, section 5) [%].
PAPER_MEAN_REDUCTION_PERCENT = (84.36, 85.42)
WALKS = [
    ROOT / "datasets/walking/generated/scenario_30s_seed1.csv",
    ROOT / "datasets/walking/generated/scenario_60s.csv",
]


def test_paper_settings_reproduce_table_1(tmp_path: Path) -> None:
    model = tmp_path / "model.yaml"
    reference_model().save(model)
    out = tmp_path / "metrics.json"
    argv = ["simulate", "--model", str(model), "--trajectory", *map(str, WALKS)]
    argv += ["--settings", str(ROOT / "studies/settings/paper.yaml")]
    assert main([*argv, "--out", str(out)]) == 0
    metrics = json.loads(out.read_text())
    summary = metrics["summary"]["proposed"]
    pid = metrics["summary"]["pid"]  # the baseline, leave-one-out over the two walks
    for axis, paper_reduction in zip(("ex", "ey"), PAPER_MEAN_REDUCTION_PERCENT, strict=True):
        ours = 100 * (1 - summary[f"mean_abs_{axis}_cm"] / pid[f"mean_abs_{axis}_cm"])
        assert abs(ours - paper_reduction) <= 10.0, (axis, ours)
    assert summary["stable_runs"] == summary["runs"] == 2
    (mean_x, mean_y), (max_x, max_y) = (
        PAPER_TABLE_1_PROPOSED_CM["mean"],
        PAPER_TABLE_1_PROPOSED_CM["max"],
    )
    assert summary["mean_abs_ex_cm"] <= 1.5 * mean_x
    assert summary["mean_abs_ey_cm"] <= 1.5 * mean_y
    assert summary["max_abs_ex_cm"] <= 2.0 * max_x
    assert summary["max_abs_ey_cm"] <= 2.0 * max_y
    assert summary["mean_abs_ex_cm"] >= mean_x / 20 and summary["mean_abs_ey_cm"] >= mean_y / 20
    provenance = metrics["provenance"]
    assert provenance["observer_input"] == "command" and provenance["drive"]["preset"] == "paper"
    assert provenance["delay_samples"] == 0


def test_default_drive_is_not_the_paper_drive(tmp_path: Path) -> None:
    # The same walks on the default drive (24 V, 60 rad/s, encoder speed) with the paper's
    # literal observer input: the voltage limit binds and the paper's numbers are not reached,
    # which is what the one-change table of docs/results.md separates.
    model = tmp_path / "model.yaml"
    reference_model().save(model)
    out = tmp_path / "metrics.json"
    argv = ["simulate", "--model", str(model), "--trajectory", str(WALKS[0]), "--no-compare"]
    argv += ["--settings", str(ROOT / "studies/settings/paper.yaml"), "--drive", "default"]
    assert main([*argv, "--out", str(out)]) == 0
    summary = json.loads(out.read_text())["summary"]["proposed"]
    assert summary["stable_runs"] == 0  # d_hat reached its clamp: the runtime would stop
