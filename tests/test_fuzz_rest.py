"""Fuzz the rest: trajectories in all four formats, output paths, and the runtime controller.

The contract, as in :mod:`test_fuzz_inputs`: a bad input is one line naming the file, exit code 3
(the library raises the matching :class:`~mrba_tune.errors.BadInputError`), in bounded time,
with nothing written; a good one works. The runtime controller never raises on a sample, never
commands beyond its limits or a non-finite number, and says why whenever it stopped.
Cases are derandomised (the same every run), so a failure is reproducible.
"""

from __future__ import annotations

import math
import os
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_trajectories import OPENSIM_NAMES, waist_markers_world, write_c3d, write_csv, write_trc
from test_trajectory_rigs import RIGS, pelvis_path, write_bvh

from mrba_tune.cli import main
from mrba_tune.control.controller import STOP_KINDS, Controller
from mrba_tune.control.gains import paper_gains, save_gains
from mrba_tune.data.trajectories import HumanTrajectory, load_trajectory
from mrba_tune.errors import TrajectoryFormatError

CASE_BOUND_S = 30.0
FUZZ = settings(
    max_examples=25,
    deadline=None,  # bounded by CASE_BOUND_S per case
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,
)


# ------------------------------------------------------------------------------------------------
# Trajectories: one valid file of a known walk a format, one mutation each
# ------------------------------------------------------------------------------------------------

RATE_HZ = 100.0
MUTATIONS = (
    "none",
    "time_scale",  # a clock in ms, us, ns, or minutes
    "frame_rate",  # C3D/TRC/BVH: an implausible declared rate
    "gap",
    "degrees",
    "nan",
    "few_rows",
    "reverse",
    "jump",
    "garbage",
    "truncate",
)


def _walk(rows: int) -> tuple[np.ndarray, ...]:
    time_s = np.arange(rows) / RATE_HZ
    x, y, heading, _height, _roll = pelvis_path(time_s)
    return time_s, x, y, heading


@st.composite
def trajectory_files(draw: st.DrawFn) -> dict[str, Any]:
    """A format, a mutation and its parameters (the file is written by :func:`_write`)."""
    return {
        "format": draw(st.sampled_from(("csv", "c3d", "trc", "bvh"))),
        "mutation": draw(st.sampled_from(MUTATIONS)),
        "factor": draw(st.sampled_from((1e3, 1e6, 1e9, 1 / 60.0))),
        "rate_hz": draw(st.sampled_from((1e-7, 1e-3, 3.0, 2e5, 1e9))),
        "gap_s": draw(st.sampled_from((0.12, 1.0, 1e4, 1e9))),
        "row": draw(st.integers(1, 200)),
        "rows": draw(st.integers(0, 90)),
        "jump_m": draw(st.sampled_from((5.0, 1e5, 1e300))),
        "junk": draw(st.binary(min_size=0, max_size=200)),
        "cut": draw(st.floats(0.05, 0.95)),
    }


def _write(folder: Path, case: dict[str, Any]) -> Path:
    kind, mutation = case["format"], case["mutation"]
    time_s, x, y, heading = _walk(301)
    rate = RATE_HZ
    if mutation == "time_scale":
        time_s = time_s * case["factor"]
        rate = RATE_HZ / case["factor"]
    elif mutation == "frame_rate":
        rate = case["rate_hz"]
        time_s = np.arange(time_s.size) / rate
    elif mutation == "gap":
        time_s = time_s + np.where(np.arange(time_s.size) >= case["row"], case["gap_s"], 0.0)
    elif mutation == "degrees":
        heading = np.degrees(heading)
    elif mutation == "nan":
        x = x.copy()
        x[case["row"]] = math.nan
    elif mutation == "few_rows":
        time_s, x, y, heading = (c[: case["rows"]] for c in (time_s, x, y, heading))
    elif mutation == "reverse":
        time_s = time_s[::-1].copy()
    elif mutation == "jump":
        x = x + np.where(np.arange(x.size) >= case["row"], case["jump_m"], 0.0)
    path = folder / f"walk.{kind}"
    if kind == "csv":
        write_csv(path, time_s, x, y, heading)
    elif kind == "c3d":
        markers = waist_markers_world(x, y, heading)
        names = ("L_IAS", "R_IAS", "L_IPS", "R_IPS")
        try:
            write_c3d(path, rate if math.isfinite(rate) else 1.0, markers, names)
        except (RuntimeError, ValueError, OverflowError):
            path.write_bytes(b"")  # ezc3d cannot write it: an empty file is a case too
    elif kind == "trc":
        if time_s.size >= 2 and time_s[-1] != time_s[0]:
            write_trc(path, time_s, waist_markers_world(x, y, heading), OPENSIM_NAMES)
        else:
            path.write_text("PathFileType\t4\t(X/Y/Z)\tw.trc\n")
    else:
        import dataclasses

        rig = dataclasses.replace(RIGS["translating-root-z-up-m-120hz"], rate_hz=rate)
        duration = 3.0 if mutation != "few_rows" else case["rows"] / max(rate, 1e-9)
        if mutation in ("none", "frame_rate", "time_scale", "few_rows") and duration < 1e4:
            write_bvh(path, rig, duration_s=max(duration, 0.0))
        else:
            # Mutations of the samples: write the walk at 120 Hz and edit the motion lines.
            write_bvh(path, RIGS["translating-root-z-up-m-120hz"], duration_s=3.0)
            _mutate_bvh(path, mutation, case)
    if mutation == "garbage":
        path.write_bytes(case["junk"])
    elif mutation == "truncate":
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * case["cut"])])
    return path


def _mutate_bvh(path: Path, mutation: str, case: dict[str, Any]) -> None:
    lines = path.read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 1
    row = start + min(case["row"], len(lines) - start - 1)
    values = lines[row].split()
    if mutation == "nan":
        values[0] = "nan"
    elif mutation == "jump":
        values[0] = repr(float(values[0]) + case["jump_m"])
    elif mutation == "degrees":
        values[-1] = repr(float(values[-1]) * 1e3)
    lines[row] = " ".join(values)
    path.write_text("\n".join(lines) + "\n")


def _must_refuse(case: dict[str, Any]) -> bool:
    """Mutations no reader may accept (the rest may be repaired: a marker gap is filled)."""
    kind, mutation = case["format"], case["mutation"]
    if mutation == "time_scale":
        return bool(case["factor"] >= 1e3)
    if mutation == "frame_rate":
        return True  # every drawn rate is outside 10 Hz to 10 kHz
    if mutation in ("gap", "few_rows"):
        return kind in ("csv", "trc") and (mutation == "gap" or case["rows"] < RATE_HZ)
    return (mutation, kind) in (("degrees", "csv"), ("reverse", "csv"), ("nan", "csv"))


def _check_trajectory(walk: HumanTrajectory) -> None:
    for values in (walk.time_s, walk.x_m, walk.y_m, walk.heading_rad):
        assert np.all(np.isfinite(values))
    assert walk.duration_s >= 1.0 - 1e-9
    np.testing.assert_allclose(np.diff(walk.time_s), 1.0 / walk.sample_rate_hz, rtol=1e-9)


@FUZZ
@given(case=trajectory_files())
def test_fuzzed_trajectories_of_every_format_keep_the_contract(
    tmp_path_factory: pytest.TempPathFactory, case: dict[str, Any]
) -> None:
    folder = tmp_path_factory.mktemp("walk")
    path = _write(folder, case)
    start = time.monotonic()
    try:
        walk = load_trajectory(path)
    except TrajectoryFormatError as error:
        message = str(error)
        assert "\n" not in message and str(path) in message, message
        assert case["mutation"] != "none", message
    else:
        assert not _must_refuse(case), f"accepted: {case['format']} {case['mutation']}"
        _check_trajectory(walk)
        if case["mutation"] == "none":
            time_s, x, _y, _h = _walk(301)
            assert walk.x_m[0] == pytest.approx(x[0], abs=0.01)  # the walk it is
    assert time.monotonic() - start < CASE_BOUND_S


@pytest.mark.parametrize("kind", ["csv", "c3d", "trc", "bvh"])
def test_the_unmutated_fuzz_walk_of_every_format_is_read(tmp_path: Path, kind: str) -> None:
    case = {"format": kind, "mutation": "none", "row": 1, "rows": 0}
    _check_trajectory(load_trajectory(_write(tmp_path, case)))


# ------------------------------------------------------------------------------------------------
# Output paths
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def gain_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("gains") / "gains.yaml"
    # a gain file that records a real actuator (the v3 load rule): the paper drive at
    # 300 rad/s, where the paper's gains pass the margin floors
    from dataclasses import replace as _replace

    from mrba_tune.ident.synthetic import reference_model as _reference
    from mrba_tune.plant.drive import DRIVE_PRESETS as _DRIVES
    from mrba_tune.plant.model import Plant as _Plant
    from mrba_tune.plant.robot import RobotConfig as _Robot

    fast = _replace(_DRIVES["paper"], bandwidth_rad_s=300.0)
    save_gains(paper_gains(), path, actuator=_Plant.build(_reference(), _Robot(drive=fast)))
    return path


_PARTS = (
    "plain",
    "input",
    "symlink_to_input",
    "hardlink_to_input",
    "folder",
    "loop",
    "long_name",
    "below_a_file",
    "new_folders",
    "dotdot_to_input",
    "dangling_link",
    "device",
    "unicode",
)


@FUZZ
@given(part=st.sampled_from(_PARTS), length=st.integers(200, 320), depth=st.integers(1, 3))
def test_fuzzed_output_paths_never_replace_an_input_and_fail_in_one_line(
    tmp_path_factory: pytest.TempPathFactory,
    capsys: pytest.CaptureFixture[str],
    gain_file: Path,
    part: str,
    length: int,
    depth: int,
) -> None:
    folder = tmp_path_factory.mktemp("out")
    source = folder / "in.yaml"
    shutil.copy(gain_file, source)
    before = source.read_bytes()
    target = _output_path(folder, source, part, length, depth)
    capsys.readouterr()
    start = time.monotonic()
    code = main(["export", str(source), "--format", "ros2", "--out", str(target)])
    error = capsys.readouterr().err
    assert time.monotonic() - start < CASE_BOUND_S
    assert "internal error" not in error and "Traceback" not in error, error
    assert source.read_bytes() == before, "the input was changed"
    if code == 0:
        assert Path(target).is_file() and not Path(target).is_symlink()
    else:
        assert code == 3, error
        lines = error.strip().splitlines()
        assert len(lines) == 1 and str(target) in lines[0], error
    leftovers = [p for p in folder.rglob("*.tmp") if not p.is_symlink()]
    assert leftovers == [], leftovers


def _output_path(folder: Path, source: Path, part: str, length: int, depth: int) -> Path:
    if part == "plain":
        return folder / "robot.yaml"
    if part == "input":
        return source
    if part == "symlink_to_input":
        (folder / "link.yaml").symlink_to(source)
        return folder / "link.yaml"
    if part == "hardlink_to_input":
        os.link(source, folder / "hard.yaml")
        return folder / "hard.yaml"
    if part == "folder":
        (folder / "a_folder").mkdir()
        return folder / "a_folder"
    if part == "loop":
        (folder / "loop.yaml").symlink_to(folder / "loop.yaml")
        return folder / "loop.yaml"
    if part == "long_name":
        return folder / ("n" * length + ".yaml")
    if part == "below_a_file":
        return source / "robot.yaml"
    if part == "new_folders":
        return folder.joinpath(*["sub"] * depth, "robot.yaml")
    if part == "dotdot_to_input":
        (folder / "sub").mkdir()
        return folder / "sub" / ".." / "in.yaml"
    if part == "dangling_link":
        (folder / "dangling.yaml").symlink_to(folder / "nowhere" / "x.yaml")
        return folder / "dangling.yaml"
    if part == "device":
        return Path(os.devnull)
    return folder / "réglage_机器人.yaml"


# ------------------------------------------------------------------------------------------------
# The runtime controller: random pose streams
# ------------------------------------------------------------------------------------------------

_STEPS = st.lists(
    st.tuples(
        st.sampled_from(("near", "far", "jump", "nan", "inf", "tiny_x", "same_t", "gap", "back")),
        st.floats(-1.0, 1.0),
        st.floats(-1.0, 1.0),
    ),
    min_size=1,
    max_size=120,
)


@settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(steps=_STEPS, timed=st.booleans())
def test_fuzzed_pose_streams_never_exceed_the_limits_and_every_stop_has_a_reason(
    steps: list[tuple[str, float, float]], timed: bool
) -> None:
    gains = paper_gains()
    limits = gains.limits
    controller = Controller.from_gains(gains)
    h = controller.sample_period_s
    t_s = 0.0
    stopped_at: str | None = None
    previous = (0.0, 0.0)
    steps_allowed = (
        limits.max_linear_deceleration_m_s2 * h + 1e-12,
        limits.max_angular_deceleration_rad_s2 * h + 1e-12,
    )
    for kind, a, b in steps:
        x_m, y_m = 0.5 + 0.05 * a, 0.3 * b
        if kind == "far":  # the arm's edge: large errors, saturating commands
            x_m, y_m = 0.2 + 0.3 * abs(a), 0.45 * b
        elif kind == "jump":
            x_m, y_m = 0.5 + 10.0 * a, 10.0 * b
        elif kind == "nan":
            x_m = math.nan
        elif kind == "inf":
            y_m = math.inf * (1 if b >= 0 else -1)
        elif kind == "tiny_x":
            x_m = 1e-3 * a
        t_s += {"same_t": 0.0, "gap": 10 * h, "back": -h}.get(kind, h)
        v_r, w_r = controller.step_pose(x_m, y_m, t_s=t_s if timed else None)
        assert math.isfinite(v_r) and math.isfinite(w_r), (kind, v_r, w_r)
        assert abs(v_r) <= limits.max_linear_speed_m_s, (kind, v_r)
        assert abs(w_r) <= limits.max_angular_speed_rad_s, (kind, w_r)
        reason = controller.last_stop_reason
        if controller.stopped:
            assert reason is not None and reason.kind in STOP_KINDS and reason.message
            # a controlled stop: each command ramps towards zero within its deceleration
            # limit, never changing sign, from the last command sent
            for now, before, allowed in zip((v_r, w_r), previous, steps_allowed, strict=True):
                assert now * before >= 0.0 and abs(now) <= abs(before) + 1e-15, (now, before)
                assert abs(before) - abs(now) <= allowed, (now, before)
            if stopped_at is None:
                stopped_at = reason.kind
            assert reason.kind == stopped_at, "a latched stop changed its reason"
        else:
            assert stopped_at is None, "a latched stop was released without reset()"
            assert reason is None
        previous = (v_r, w_r)


def test_a_saturating_stream_reaches_the_angular_limit_exactly_not_one_ulp_over() -> None:
    """The audit's case through the runtime: w_r at the limit, never 3.0000000000000004."""
    controller = Controller.from_gains(paper_gains())
    limit = paper_gains().limits.max_angular_speed_rad_s
    rng = np.random.default_rng(11)
    peak = 0.0
    for k in range(2000):
        if controller.stopped:
            controller.reset()
        y_m = rng.uniform(-0.45, 0.45)
        _v, w_r = controller.step_pose(rng.uniform(0.2, 0.35), y_m, t_s=k * 0.005)
        peak = max(peak, abs(w_r))
        assert abs(w_r) <= limit
    assert peak >= np.nextafter(limit, 0.0)  # the limit was reached: the test saturates
