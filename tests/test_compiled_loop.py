"""The compiled closed loop (mrba_tune.sim.compiled) against the reference numpy loop.

Known truth: the reference loop of mrba_tune.sim.closed_loop (itself checked against
hand-computed cases in test_closed_loop.py). Every shipped walk (datasets/walking), cut to 1 s
around its walking onset, runs with ideal and quantised sensors, the proposed controller and the
PID, every observer input and delays 0-2, on a base whose battery voltage and speed limits bind;
both loops must give the same positions to 1e-12 m, the same stop reason at the same sample,
and the same metrics.

Why speeds and voltages get a wider tolerance: numpy's exp and sin (SIMD) and LLVM's (libm)
differ in the last bit now and then, and with ideal sensors the drive estimates the wheel speed
from the wheel-angle increment over one 1 ms drive period, which divides a last-bit difference
of a 10 rad angle (2e-15) by 1e-3 and multiplies it by the PI gain (30 V s/rad): 1e-10 V. The
positions stay within 3e-14 m on these walks; with quantised sensors every series agrees to
2e-15.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest

import mrba_tune.sim
from mrba_tune.control.controller import D_HAT_LIMIT_M_S
from mrba_tune.control.gains import OBSERVER_INPUTS, GainSet, PidGains, paper_gains
from mrba_tune.data.trajectories import HumanTrajectory, load_trajectory
from mrba_tune.errors import ConfigError
from mrba_tune.plant.drive import DRIVE_PRESETS, DriveModel
from mrba_tune.plant.robot import RobotConfig, nominal_motor_model
from mrba_tune.sim import closed_loop
from mrba_tune.sim.closed_loop import SERIES, SimulationResult, simulate, simulate_batch
from mrba_tune.sim.metrics import run_metrics

ROOT = Path(__file__).resolve().parents[1]
WALK_FILES = sorted(
    path
    for path in (ROOT / "datasets" / "walking").rglob("*")
    if path.suffix.lower() in (".c3d", ".bvh", ".trc", ".csv")
)
RATE_HZ = 200.0
WINDOW_S = 1.0
PER_STEP_WINDOW_S = 0.75  # the reference per-step loop runs about 2,400 steps/s
TOLERANCE = 1e-12  # [m]: the positions, and every series of a run with quantised sensors
# Series in m/s, rad/s and V (see the module docstring) and the metrics built on them.
RATE_TOLERANCE = 1e-9
VOLTAGE_TOLERANCE = 1e-8
METRES = (
    "human_pose_world",
    "robot_pose_world",
    "relative_pose",
    "measured_pose",
    "arm_residual_m",
    "error_m",
    "x_hat_m",
)
MODEL = nominal_motor_model()
# A 12 V battery: the wheels top out near 0.9 m/s, below the fastest walks (1.5-1.8 m/s), so the
# drive's voltage saturates; the default drive and arm otherwise.
WEAK_BATTERY = RobotConfig(battery_voltage_V=12.0)


def gain_sets(observer_input: str = "applied") -> list[GainSet]:
    """The paper's gains, a PID, and the paper's gains with a speed limit that binds."""
    paper = paper_gains(observer_input=observer_input)
    limited = dataclasses.replace(
        paper, limits=dataclasses.replace(paper.limits, max_linear_speed_m_s=0.7)
    )
    pid = GainSet(
        controller="pid",
        pid=PidGains(kp=(4.0, 4.0), ki=(2.0, 2.0), kd=(0.05, 0.05), derivative_filter_hz=20.0),
        observer_input=observer_input,
    )
    return [paper, pid, limited]


def cut(walk: HumanTrajectory, start_s: float, duration_s: float) -> HumanTrajectory:
    first = int(round(start_s * RATE_HZ))
    part = slice(first, first + int(round(duration_s * RATE_HZ)))
    time_s = walk.time_s[part] - walk.time_s[first]
    onset = max(0.0, walk.walking_onset_s - start_s)
    return HumanTrajectory(
        walk.name,
        time_s,
        walk.x_m[part].copy(),
        walk.y_m[part].copy(),
        walk.heading_rad[part].copy(),
        RATE_HZ,
        onset,
    )


@cache
def walks() -> tuple[HumanTrajectory, ...]:
    """Every shipped walk, 1 s of it starting 0.5 s before its walking onset."""
    out = []
    for path in WALK_FILES:
        walk = load_trajectory(path, sample_rate_hz=RATE_HZ)
        start = max(0.0, walk.walking_onset_s - 0.5)
        out.append(cut(walk, start, min(WINDOW_S, walk.duration_s - start)))
    return tuple(out)


def assert_same_run(compiled: SimulationResult, reference: SimulationResult) -> None:
    where = f"{reference.trajectory}/{reference.controller}"
    assert (compiled.stable, compiled.stop_reason, compiled.samples) == (
        reference.stable,
        reference.stop_reason,
        reference.samples,
    ), where
    quantised = not reference.ideal_sensors
    for name in SERIES:
        a, b = getattr(compiled, name), getattr(reference, name)
        assert a.shape == b.shape and a.dtype == b.dtype, (where, name)
        if a.dtype == bool:
            np.testing.assert_array_equal(a, b, err_msg=f"{where} {name}")
            continue
        tolerance = (
            TOLERANCE
            if name in METRES or quantised
            else VOLTAGE_TOLERANCE
            if name == "voltage_V"
            else RATE_TOLERANCE
        )
        np.testing.assert_allclose(a, b, rtol=0, atol=tolerance, err_msg=f"{where} {name}")
    for key, value in run_metrics(reference).__dict__.items():
        other = run_metrics(compiled).__dict__[key]
        if isinstance(value, float):
            assert other == pytest.approx(value, rel=VOLTAGE_TOLERANCE, abs=VOLTAGE_TOLERANCE), (
                where,
                key,
            )
        else:
            assert other == value, (where, key)


def test_every_shipped_walk_is_tested() -> None:
    assert len(WALK_FILES) >= 8
    assert {p.suffix.lower() for p in WALK_FILES} == {".c3d", ".bvh", ".trc", ".csv"}


@pytest.mark.parametrize("ideal_sensors", [False, True])
@pytest.mark.parametrize("delay_samples", [0, 1, 2])
def test_batched_loops_agree_on_every_walk(ideal_sensors: bool, delay_samples: int) -> None:
    # Every gain set with every observer input (the gain set's own) and both anti-windup modes,
    # on every walk, in one batch.
    sets = [
        dataclasses.replace(gains, anti_windup=mode)
        for source in OBSERVER_INPUTS
        for gains in gain_sets(source)
        for mode in ("none", "conditional")
        if mode == "none" or gains.controller == "proposed"
    ]
    options = {
        "ideal_sensors": ideal_sensors,
        "delay_samples": delay_samples,
        "start": "walking",
        "record": "full",
    }
    compiled = simulate_batch(walks(), MODEL, sets, WEAK_BATTERY, engine="compiled", **options)  # type: ignore[arg-type]
    reference = simulate_batch(walks(), MODEL, sets, WEAK_BATTERY, engine="reference", **options)  # type: ignore[arg-type]
    for row_compiled, row_reference in zip(compiled.runs, reference.runs, strict=True):
        for a, b in zip(row_compiled, row_reference, strict=True):
            assert_same_run(a, b)
    runs = [run for row in reference.runs for run in row]
    # The limits bind: the battery saturates and the speed limit scales the command somewhere.
    assert any(run.voltage_saturated.any() for run in runs)
    assert any(run.command_clipped.any() for run in runs)


DRIVES = {
    **DRIVE_PRESETS,
    # No feed-forward, no battery limit, exact speed: the other branches of the speed loop.
    "bare": DriveModel(
        speed_estimate="exact", speed_filter_hz=0.0, feedforward=False, saturation=False
    ),
}


@pytest.mark.parametrize("drive", sorted(DRIVES))
def test_batched_loops_agree_on_every_drive(drive: str) -> None:
    # Two substeps a drive period and a torque offset, quantised sensors.
    model = nominal_motor_model(torque_offset=0.05)
    robot = dataclasses.replace(WEAK_BATTERY, drive=DRIVES[drive])
    options = {
        "delay_samples": 1,
        "substeps": 2,
        "start": "walking",
        "record": "full",
    }
    sets = gain_sets()[:2]
    chosen = walks()[::2]
    compiled = simulate_batch(chosen, model, sets, robot, engine="compiled", **options)  # type: ignore[arg-type]
    reference = simulate_batch(chosen, model, sets, robot, engine="reference", **options)  # type: ignore[arg-type]
    for row_compiled, row_reference in zip(compiled.runs, reference.runs, strict=True):
        for a, b in zip(row_compiled, row_reference, strict=True):
            assert_same_run(a, b)


def test_agreement_is_within_the_loops_own_sensitivity_when_it_amplifies() -> None:
    # The arm ideal, the wheel encoders counted, the battery saturating half the time on the
    # in-place walk: this loop amplifies a last-bit difference about 10x every 20 samples, so
    # no two implementations can agree to 1e-12 m here. The reference against itself with the
    # walk moved by 1e-15 m is the yardstick: the compiled loop stays within it.
    model = nominal_motor_model(torque_offset=0.05)
    walk = next(w for w in walks() if w.name == "subject01_walk1")
    moved = dataclasses.replace(walk, x_m=walk.x_m + 1e-15)
    options = {
        "quantise_arm": False,
        "quantise_wheel_encoders": True,
        "delay_samples": 1,
        "substeps": 2,
        "start": "walking",
        "record": "full",
    }
    gains = gain_sets()[:1]
    runs = {
        name: simulate_batch([w], model, gains, WEAK_BATTERY, engine=engine, **options).runs[0][0]  # type: ignore[arg-type]
        for name, w, engine in (
            ("compiled", walk, "compiled"),
            ("reference", walk, "reference"),
            ("moved", moved, "reference"),
        )
    }
    reference = runs["reference"]
    assert runs["compiled"].samples == reference.samples == runs["moved"].samples
    for name in ("robot_pose_world", "error_m", "voltage_V", "wheel_speed_rad_s"):
        own = np.max(np.abs(getattr(runs["moved"], name) - getattr(reference, name)))
        ours = np.max(np.abs(getattr(runs["compiled"], name) - getattr(reference, name)))
        assert own > 1e-12  # the loop does amplify
        assert ours <= 10 * own, name


@pytest.mark.parametrize("ideal_sensors", [False, True])
def test_per_step_loops_agree_on_every_walk(ideal_sensors: bool) -> None:
    # One (controller, observer input, delay) per walk, rotating through the combinations.
    sets = gain_sets()
    for index, full_walk in enumerate(walks()):
        walk = cut(full_walk, 0.0, PER_STEP_WINDOW_S)
        gains = sets[index % 2]
        options = {
            "ideal_sensors": ideal_sensors,
            "observer_input": OBSERVER_INPUTS[index % 3],
            "delay_samples": (index + int(ideal_sensors)) % 3,
            "start": "walking" if index % 2 else "rest",
        }
        compiled = simulate(walk, MODEL, gains, WEAK_BATTERY, engine="compiled", **options)  # type: ignore[arg-type]
        reference = simulate(walk, MODEL, gains, WEAK_BATTERY, engine="reference", **options)  # type: ignore[arg-type]
        assert_same_run(compiled, reference)


def test_the_d_hat_clamp_stops_both_loops_at_the_same_sample() -> None:
    # The 'command' observer input winds up when the speed limit binds behind a fast walker:
    # d_hat runs into its clamp. The run used to stop there; it now degrades (d_hat held at
    # the clamp, the speed limit halved to 0.15 m/s) and the walker leaves the arm's reach
    # within the 0.5 s the clamp may persist (the degraded mode's stop and ramp are compared in
    # tests/test_safety_near_person.py). Both loops degrade and end at the same samples.
    walk = next(w for w in walks() if w.name.lower().startswith("qualisys"))
    paper = paper_gains(observer_input="command")
    gains = dataclasses.replace(
        paper, limits=dataclasses.replace(paper.limits, max_linear_speed_m_s=0.3)
    )
    runs = {
        engine: simulate(walk, MODEL, gains, delay_samples=1, engine=engine)
        for engine in ("compiled", "reference")
    }
    batches = {
        engine: simulate_batch(
            [walk], MODEL, [gains], delay_samples=1, record="full", engine=engine
        )
        for engine in ("compiled", "reference")
    }
    reference = runs["reference"]
    assert not reference.stable and "left the arm's reach" in reference.stop_reason
    assert reference.d_hat_m_s[:, 0].max() == D_HAT_LIMIT_M_S and reference.degraded.sum() > 10
    assert 1 < reference.samples < walk.time_s.size
    assert_same_run(runs["compiled"], reference)
    assert_same_run(batches["compiled"].runs[0][0], batches["reference"].runs[0][0])
    assert batches["compiled"].runs[0][0].samples == reference.samples


def test_the_other_stops_happen_at_the_same_sample_with_the_same_words() -> None:
    # A person walking backwards into the robot (closer than min_x_m), and one who runs off
    # (out of the arm's reach by more than the divergence threshold).
    t = np.arange(0.0, 2.0, 1.0 / RATE_HZ)
    backwards = HumanTrajectory(
        "backwards", t, -(np.clip(t - 0.2, 0, None) ** 2), 0 * t, 0 * t, RATE_HZ, 0.2
    )
    away = HumanTrajectory(
        "away", t, 0.8 * np.clip(t - 0.2, 0, None) ** 2, 0 * t, 0 * t, RATE_HZ, 0.2
    )
    paper = paper_gains(observer_input="applied")
    gains = dataclasses.replace(
        paper, limits=dataclasses.replace(paper.limits, max_linear_speed_m_s=0.3)
    )
    # Since the controlled stop, the backwards walker is stopped for by the controller (in the
    # per-step loops by the runtime monitor's workspace check, in the batch, which has no
    # monitor, at min_x_m) and then, still walking into the base, leaves the arm's reach during
    # the ramp: the run ends there, and the reason names both.
    cases = (
        (backwards, ("(out_of_workspace)", "during the controlled stop"), "closer than min_x_m"),
        (away, ("left the arm's reach",), "left the arm's reach"),
    )
    for walk, words, batch_words in cases:
        for ideal in (False, True):
            runs = [
                simulate(walk, MODEL, gains, ideal_sensors=ideal, engine=engine)
                for engine in ("compiled", "reference")
            ]
            assert all(w in runs[1].stop_reason for w in words), runs[1].stop_reason
            assert 1 < runs[1].samples < t.size
            assert_same_run(*runs)
            batches = [
                simulate_batch(
                    [walk], MODEL, [gains], ideal_sensors=ideal, record="full", engine=engine
                ).runs[0][0]
                for engine in ("compiled", "reference")
            ]
            assert batch_words in batches[1].stop_reason, batches[1].stop_reason
            assert_same_run(*batches)


def test_the_runtime_monitor_latches_in_both_per_step_loops() -> None:
    # The person steps 0.4 m forward, faster than a 0.05 m/s speed limit lets the base follow:
    # ideal sensors then report a pose beyond the sliders' travel (0.85 m) and the runtime
    # controller (run by the per-step loop) latches its stop. The run used to go on with the
    # zero command, reported stable; since the controlled stop it follows the ramp (0.05 m/s
    # at 1 m/s^2: 10 samples) to rest and ends there, reported as the controller's stop.
    t = np.arange(0.0, 1.5, 1.0 / RATE_HZ)
    x = 0.4 * np.clip((t - 0.2) / 0.4, 0.0, 1.0)
    walk = HumanTrajectory("step", t, x, np.zeros_like(t), np.zeros_like(t), RATE_HZ, 0.2)
    paper = paper_gains(observer_input="applied")
    gains = dataclasses.replace(
        paper, limits=dataclasses.replace(paper.limits, max_linear_speed_m_s=0.05)
    )
    runs = {
        engine: simulate(walk, MODEL, gains, ideal_sensors=True, engine=engine)
        for engine in ("compiled", "reference")
    }
    reference = runs["reference"]
    assert not reference.stable and "(out_of_workspace)" in reference.stop_reason
    assert "at rest at t" in reference.stop_reason and reference.samples < t.size
    stopping = np.flatnonzero(reference.stopping)
    assert np.all(reference.command[-1] == 0.0) and reference.command[stopping[0] - 1, 0] == 0.05
    assert 1 <= stopping.size <= 11
    assert_same_run(runs["compiled"], reference)


def test_parallel_and_serial_batches_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    from mrba_tune.sim import compiled

    monkeypatch.setattr(compiled, "PARALLEL_MIN_STEPS", 0)  # parallel even for a small batch
    sets = gain_sets()
    serial = simulate_batch(walks()[:3], MODEL, sets, parallel=False)
    parallel = simulate_batch(walks()[:3], MODEL, sets, parallel=True)
    for row_a, row_b in zip(serial.runs, parallel.runs, strict=True):
        for a, b in zip(row_a, row_b, strict=True):
            assert a.samples == b.samples
            np.testing.assert_array_equal(a.error_m, b.error_m)


def test_unknown_engine_is_refused_with_the_closest_match() -> None:
    walk = walks()[0]
    with pytest.raises(ConfigError, match="did you mean 'compiled'"):
        simulate(walk, MODEL, paper_gains(), engine="compile")
    with pytest.raises(ConfigError, match="engine 'numpy' unknown"):
        simulate_batch([walk], MODEL, [paper_gains()], engine="numpy")


def test_without_numba_the_reference_loop_runs_and_says_so_once(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    walk = walks()[0]
    expected = simulate(walk, MODEL, paper_gains(), engine="reference")
    monkeypatch.setitem(sys.modules, "numba", None)  # import numba raises ImportError
    monkeypatch.delitem(sys.modules, "mrba_tune.sim.compiled", raising=False)
    monkeypatch.delattr(mrba_tune.sim, "compiled", raising=False)
    closed_loop._compiled_loop.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="compiled closed loop is not available") as seen:
            first = simulate(walk, MODEL, paper_gains())
            second = simulate_batch([walk], MODEL, [paper_gains()], record="full")
        assert len(seen) == 1
    finally:
        closed_loop._compiled_loop.cache_clear()
    assert_same_run(first, expected)
    assert_same_run(second.runs[0][0], expected)


def test_simulate_command_runs_either_engine_with_the_same_metrics(tmp_path: Path) -> None:
    from mrba_tune.cli import main

    model = tmp_path / "model.yaml"
    MODEL.save(model)
    walk_file = next(path for path in WALK_FILES if path.name == "Qualisys.c3d")
    metrics = {}
    for engine in ("compiled", "reference"):
        out = tmp_path / f"{engine}.json"
        code = main(
            [
                "simulate",
                "--model",
                str(model),
                "--trajectory",
                str(walk_file),
                "--no-compare",
                "--engine",
                engine,
                "--out",
                str(out),
            ]
        )
        assert code == 0
        metrics[engine] = json.loads(out.read_text())
        assert metrics[engine]["provenance"]["engine"] == engine
    (compiled,), (reference,) = metrics["compiled"]["runs"], metrics["reference"]["runs"]
    assert compiled.keys() == reference.keys()
    for key, value in reference.items():
        if isinstance(value, float):
            assert compiled[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key
        else:
            assert compiled[key] == value, key
