"""The public API: the notebook snippet of the package docstring runs, with a DataFrame and with
a file, on known truth.

The drive logs are the shipped synthetic ones, simulated from ``reference_model()`` (the truth
the identified parameters are held to); the walk is a short generated scenario; the tuning runs
on a tiny budget (its optimum is not the point here, the chain is).
"""

from __future__ import annotations

import inspect
import math
from pathlib import Path
from typing import Any

import matplotlib
import pandas as pd
import pytest

import mrba_tune as mt
from mrba_tune.errors import LogFormatError
from mrba_tune.ident.synthetic import reference_model

matplotlib.use("Agg")

ROOT = Path(__file__).resolve().parents[1]
DRIVE = ROOT / "datasets" / "drive" / "synthetic"
FIX = {"left.input_gain": 1.42, "right.input_gain": 1.38}  # the reference input gains
FREE = ("inertia", "viscous_friction", "coulomb_friction")
TINY_TUNING: dict[str, Any] = {
    # 24 points (the default): of 8, none of the PID's meets the safety check's margin floors on
    # the default drive, and the tuner refuses.
    "sweep": {"sweep_points": 24, "workers": 1},
    "optimiser": {"starts": 1, "max_iterations": 2},
    "evaluation": {"folds": 0, "robustness_samples": 1, "delays": [0]},
    "seed": 1,
}


def _first_seconds(name: str, seconds: float) -> pd.DataFrame:
    frame = pd.read_csv(DRIVE / name)
    return frame[frame["time"] < seconds].reset_index(drop=True)


@pytest.fixture(scope="module")
def frames() -> tuple[pd.DataFrame, pd.DataFrame]:
    """20 s of an estimation log and 20 s of a validation log (200 Hz, two wheels)."""
    return _first_seconds("estimation_1.csv", 20.0), _first_seconds("validation_1.csv", 20.0)


@pytest.fixture(scope="module")
def fit_from_frame(frames: tuple[pd.DataFrame, pd.DataFrame]) -> Any:
    return mt.identify([mt.read_drive_log(frames[0])], fix=FIX, starts=1)


def test_identify_from_a_dataframe_recovers_the_reference_wheels(fit_from_frame: Any) -> None:
    truth = reference_model()
    for channel in ("left", "right"):
        for name in FREE:
            expected = truth.channels[channel].parameters[name].value
            assert fit_from_frame.value(channel, name) == pytest.approx(expected, rel=0.02)
        assert fit_from_frame.parameters[channel]["input_gain"].fixed


def test_a_raw_dataframe_is_read_with_the_load_checks(frames: tuple[Any, Any]) -> None:
    """The failure the issue reports (``identify([df])``) works, and the frame is not changed."""
    frame = frames[0].copy()
    columns = list(frame.columns)
    fit = mt.identify([frame], fix=FIX, starts=1)
    assert list(frame.columns) == columns
    assert fit.value("left", "inertia") == pytest.approx(
        reference_model().channels["left"].parameters["inertia"].value, rel=0.02
    )


def test_fit_results_read_like_scipy(fit_from_frame: Any) -> None:
    fit = fit_from_frame
    names = fit.covariance_names
    assert len(fit.x) == len(names) == 8  # 4 free parameters x 2 wheels
    for value, qualified in zip(fit.x, names, strict=True):
        owner, name = qualified.split(".")
        assert value == fit.value(owner, name)
    assert fit.success is True and "termination" in fit.message
    assert fit.nfev > 0 and fit.cost > 0
    again = type(fit).from_dict(fit.to_dict())
    assert (again.nfev, again.success, again.message) == (fit.nfev, fit.success, fit.message)


def test_a_dataframe_gets_the_same_checks_as_a_file(
    frames: tuple[pd.DataFrame, pd.DataFrame], tmp_path: Path
) -> None:
    broken = frames[0].copy()
    broken.loc[10, "time"] = broken.loc[9, "time"]  # a repeated time stamp
    path = tmp_path / "broken.csv"
    broken.to_csv(path, index=False)
    with pytest.raises(LogFormatError) as from_file:
        mt.read_drive_log(path)
    with pytest.raises(LogFormatError) as from_frame:
        mt.read_drive_log(broken, name="my frame")
    assert str(from_frame.value) == str(from_file.value).replace(str(path), "my frame")
    assert "time is repeated at row 11" in str(from_frame.value)
    with pytest.raises(LogFormatError, match="at least 50 are needed"):
        mt.read_drive_log(frames[0].iloc[:10])


def test_the_notebook_snippet_with_files(
    frames: tuple[pd.DataFrame, pd.DataFrame], fit_from_frame: Any, tmp_path: Path
) -> None:
    from mrba_tune.data.gait import generate_scenario

    estimation, validation = tmp_path / "estimation.csv", tmp_path / "validation.csv"
    frames[0].to_csv(estimation, index=False)
    frames[1].to_csv(validation, index=False)
    walk_file = tmp_path / "walk.csv"
    generate_scenario(("straight",), duration_s=4.0, seed=3).to_csv(walk_file)  # short: fast

    log = mt.read_drive_log(estimation)
    model = mt.identify([log], fix=FIX, starts=1)
    # The same numbers as from the DataFrame: one reader, one set of checks.
    assert list(model.x) == pytest.approx(list(fit_from_frame.x), rel=1e-9)
    mt.save_model(model, tmp_path / "model.yaml")
    loaded = mt.load_model(tmp_path / "model.yaml")
    assert loaded.channels["left"].parameters["inertia"].value == model.value("left", "inertia")

    check = mt.validate(model, [mt.read_drive_log(validation)])
    assert check.passed
    assert all(channel.fit_percent_free_run > 95.0 for channel in check.channels)

    walk = mt.load_trajectory(walk_file)
    result = mt.simulate(model, [walk], gains=mt.paper_gains())
    (run,) = result.results
    assert run.stable and run.controller == "proposed"
    assert run.time_s[-1] == pytest.approx(walk.duration_s, abs=0.01)

    tuned = mt.tune(model, [walk], config=TINY_TUNING)
    assert tuned.status in ("converged", "budget-exhausted", "failed-best-stable-kept")
    assert tuned.success == (tuned.status == "converged")
    mt.save_gains(tuned.gains, tmp_path / "gains.yaml")
    controller = mt.Controller.from_gain_file(tmp_path / "gains.yaml")
    v_r, w_r = controller.step_pose(0.52, 0.0, t_s=0.0)
    assert math.isfinite(v_r) and math.isfinite(w_r)
    assert controller.gains.k == pytest.approx(tuned.gains.k)

    for thing in (model, check, result, run, tuned):
        axes = thing.plot()
        assert axes.lines or axes.collections
        matplotlib.pyplot.close(axes.figure)


def test_a_validation_needs_the_model_rate(fit_from_frame: Any, frames: tuple[Any, Any]) -> None:
    every_other = frames[1].iloc[::2].reset_index(drop=True)  # 100 Hz
    with pytest.raises(LogFormatError, match="sampled at 100 Hz, but the model given"):
        mt.validate(fit_from_frame, [every_other])


def test_every_public_name_has_a_numpydoc_docstring() -> None:
    assert set(dir(mt)) >= set(mt.__all__)
    for name in mt.__all__:
        if name == "__version__":
            continue
        thing = getattr(mt, name)
        doc = inspect.getdoc(thing) or ""
        assert doc.strip(), name
        if callable(thing):
            sections = ("Parameters\n----------", "Returns\n-------")
            assert any(section in doc for section in sections), name


def test_an_unknown_name_is_an_attribute_error() -> None:
    with pytest.raises(AttributeError, match="no attribute 'identfy'"):
        mt.identfy  # noqa: B018


def test_tune_is_the_function_even_after_the_tuner_package_is_imported() -> None:
    import mrba_tune.tuner.tuning  # noqa: F401
    from mrba_tune.api import tune

    assert mt.tune is tune
