"""The LESO's inputs and its anti-windup (mrba_tune.control.controller), in every loop.

Known truth: the ``predicted`` input's drive model is a first-order lag at the drive bandwidth,
whose response to a held step has a closed form (derived here, not taken from the code); the
anti-windup is conditional integration, whose effect on one sample is hand-computed; the loops
are checked against each other (compiled vs reference in test_compiled_loop.py, CasADi vs exact
below) and against the runtime ``Controller``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mrba_tune.control.controller import (
    D_HAT_LIMIT_M_S,
    Controller,
    ControllerParameters,
    controller_step,
    initial_state,
)
from mrba_tune.control.gains import GainSet, load_gains, paper_gains, save_gains
from mrba_tune.control.kinds import OBSERVER_INPUTS
from mrba_tune.data.trajectories import load_trajectory
from mrba_tune.errors import BadInputError
from mrba_tune.ident.synthetic import reference_model
from mrba_tune.plant.drive import DRIVE_PRESETS, DriveModel, prediction_lag
from mrba_tune.plant.robot import RobotConfig
from mrba_tune.sim.closed_loop import simulate

ROOT = Path(__file__).resolve().parents[1]
H = 1.0 / 200.0


def test_prediction_lag_is_the_exact_first_order_step() -> None:
    # A lag p' = w_b (u - p): over one sample with u held, p+ = u + (p - u) e^(-w_b h), and the
    # mean over the sample is u + (p - u) (1 - e^(-w_b h)) / (w_b h). At 60 rad/s and 5 ms:
    # e^-0.3 = 0.74081822, (1 - 0.74081822) / 0.3 = 0.86393927.
    memory, mean = prediction_lag(DriveModel(bandwidth_rad_s=60.0), H)
    assert memory == pytest.approx(0.74081822068, rel=1e-10)
    assert mean == pytest.approx(0.86393926440, rel=1e-10)
    assert prediction_lag(DRIVE_PRESETS["ideal"], H) == (0.0, 0.0)
    assert prediction_lag(None, H) == (0.0, 0.0)


def _parameters(
    observer_input: str, anti_windup: str, drive: DriveModel | None = None
) -> ControllerParameters:
    gains = paper_gains(observer_input=observer_input, anti_windup=anti_windup)
    return ControllerParameters.from_gains([gains], drive=drive)


def test_predicted_input_follows_the_lag_of_the_commands_sent() -> None:
    # Person held still 0.1 m beyond the set-point on x: the command is constant (k e + d_hat
    # changes, but the prediction only sees what was sent). After n samples of a held command
    # u from rest the lag gives p_n = u (1 - a^n) and the mean over sample n is u (1 - c a^n).
    drive = DriveModel(bandwidth_rad_s=20.0)
    parameters = _parameters("predicted", "none", drive)
    a, c = math.exp(-20.0 * H), (1 - math.exp(-20.0 * H)) / (20.0 * H)
    measured = np.array([[0.6, 0.0]])
    state = initial_state(measured, parameters)
    for _ in range(6):
        output = controller_step(state, measured, parameters)
        u = output.command[0, 0]  # v_r; w_r = 0 on the x axis
        # M(x) (v, 0) = (-v, 0): the LESO was fed minus the predicted mean speed
        assert state.predicted_velocity is not None
        assert output.observer_input[0, 0] == pytest.approx(
            -(u + c * (state.predicted_velocity[0, 0] - u)), abs=1e-15
        )
        assert output.state.predicted_velocity[0, 0] == pytest.approx(
            u + a * (state.predicted_velocity[0, 0] - u), abs=1e-15
        )
        state = output.state
    # the first step from rest: p_1 = u (1 - a) exactly, the mean u (1 - c)
    first = controller_step(initial_state(measured, parameters), measured, parameters)
    u0 = first.command[0, 0]
    assert first.state.predicted_velocity[0, 0] == pytest.approx(u0 * (1 - a), rel=1e-12)
    assert -first.observer_input[0, 0] == pytest.approx(u0 * (1 - c), rel=1e-12)


def test_predicted_equals_applied_on_the_ideal_drive() -> None:
    measured = np.array([[0.62, 0.05]])
    outputs = []
    for observer_input in ("applied", "predicted"):
        parameters = _parameters(observer_input, "none", DRIVE_PRESETS["ideal"])
        state = initial_state(measured, parameters)
        for _ in range(5):
            output = controller_step(state, measured, parameters)
            state = output.state
        outputs.append(output)
    np.testing.assert_array_equal(outputs[0].observer_input, outputs[1].observer_input)
    np.testing.assert_array_equal(outputs[0].state.d_hat, outputs[1].state.d_hat)


@pytest.mark.parametrize("observer_input", OBSERVER_INPUTS)
@pytest.mark.parametrize("anti_windup", ["none", "conditional"])
@pytest.mark.parametrize("drive_saturated", [False, True])
def test_conditional_integration_holds_d_hat_only_for_what_the_input_cannot_see(
    observer_input: str, anti_windup: str, drive_saturated: bool
) -> None:
    # x_hat starts 0.02 m off the reading: without a hold, d_hat moves by -beta_2 e_obs =
    # -(200/3)(0.02) = -1.3333 m/s in one step (discrete form). 'measured' sees the saturated
    # drive in the base velocity; the others do not.
    parameters = _parameters(observer_input, anti_windup)
    measured = np.array([[0.5, 0.0]])
    state = dataclasses.replace(initial_state(measured, parameters), x_hat=np.array([[0.52, 0.0]]))
    output = controller_step(
        state, measured, parameters, np.zeros((1, 2)), np.array([drive_saturated])
    )
    held = anti_windup == "conditional" and drive_saturated and observer_input != "measured"
    expected = 0.0 if held else -200.0 / 3.0 * 0.02
    assert output.state.d_hat[0, 0] == pytest.approx(expected, abs=1e-12)
    # x_hat moves either way: x_hat + h (v_o + d_hat) - beta_1 e_obs, beta_1 = 1 -> 0.5 + h v_o
    assert output.state.x_hat[0, 0] == pytest.approx(0.5 + H * output.observer_input[0, 0])


def test_conditional_integration_holds_the_command_input_while_the_speed_limit_binds() -> None:
    # 'command' feeds the unclipped v: while the speed limit scales the command, d_hat is held.
    gains = paper_gains(observer_input="command", anti_windup="conditional")
    parameters = ControllerParameters.from_gains([gains])
    far = np.array([[0.9, 0.0]])  # e_x = 0.4 m: v_r = 14.14 * 0.4 = 5.7 m/s > 2 m/s
    state = dataclasses.replace(initial_state(far, parameters), x_hat=np.array([[0.92, 0.0]]))
    output = controller_step(state, far, parameters)
    assert bool(output.clipped[0])
    assert output.state.d_hat[0, 0] == 0.0
    unheld = ControllerParameters.from_gains([dataclasses.replace(gains, anti_windup="none")])
    assert controller_step(state, far, unheld).state.d_hat[0, 0] == pytest.approx(-4 / 3)


def test_runtime_controller_takes_the_drive_flag_and_refuses_non_booleans() -> None:
    gains = paper_gains(observer_input="applied", anti_windup="conditional")
    controller = Controller(gains)
    controller.step_pose(0.5, 0.0, t_s=0.0)
    controller.step_pose(0.52, 0.0, t_s=H, drive_saturated=True)
    assert controller.state is not None
    assert controller.state.d_hat[0, 0] == 0.0  # held: the drive reported saturation
    controller.step_pose(0.52, 0.0, t_s=2 * H)
    assert controller.state.d_hat[0, 0] != 0.0
    with pytest.raises(BadInputError, match="drive_saturated"):
        controller.step_pose(0.52, 0.0, t_s=3 * H, drive_saturated="yes")  # type: ignore[arg-type]


def test_gain_file_round_trip_and_the_key_is_required_in_v3(tmp_path: Path) -> None:
    from mrba_tune.control.gains import with_actuator
    from mrba_tune.plant.model import Plant

    plant = Plant.build(reference_model(), RobotConfig())
    gains = with_actuator(
        GainSet(observer_input="predicted", anti_windup="conditional"), actuator=plant
    )
    path = tmp_path / "gains.yaml"
    save_gains(gains, path)
    loaded = load_gains(path)
    assert (loaded.observer_input, loaded.anti_windup) == ("predicted", "conditional")
    # a v3 file without the key, re-signed: refused naming it (v1/v2 files read it as "none")
    import yaml

    from mrba_tune.control.gains import CHECKSUM_PREFIX, canonical_json
    from mrba_tune.errors import ConfigError
    from mrba_tune.fileio import sha256_text

    content = yaml.safe_load(path.read_text())
    content.pop("checksum")
    del content["observer"]["anti_windup"]
    content["checksum"] = CHECKSUM_PREFIX + sha256_text(canonical_json(content))
    old = tmp_path / "old.yaml"
    old.write_text(yaml.safe_dump(content, sort_keys=False))
    with pytest.raises(ConfigError, match="anti_windup"):
        load_gains(old)


def _walk(name: str) -> Any:  # HumanTrajectory
    return load_trajectory(ROOT / "datasets" / "walking" / name)


WALKS = {
    "generated/scenario_30s_seed1.csv": "rest",
    "generated/scenario_60s.csv": "rest",
    "cmu_131/131_01.bvh": "rest",
    "cmu_131/131_02.bvh": "walking",
    "qualisys_c3d/Qualisys.c3d": "walking",
    "kineticstoolkit_c3d/walk.c3d": "walking",
    "opensim_trc/motion_capture_walk.trc": "walking",
}


@pytest.mark.slow
def test_anti_windup_keeps_the_paper_gains_off_the_d_hat_clamp_on_every_shipped_walk() -> None:
    # Measured (benchmarks/observer_inputs.py): fed the computed v without anti-windup the
    # paper's gains reach the d_hat clamp on 6 of these 7 walks with the default 24 V drive;
    # with conditional integration on none, for every observer input.
    model = reference_model()
    robot = RobotConfig()
    for name, start in WALKS.items():
        walk = _walk(name)
        literal = simulate(walk, model, paper_gains(), robot, start=start)
        for observer_input in OBSERVER_INPUTS:
            gains = paper_gains(observer_input=observer_input, anti_windup="conditional")
            run = simulate(walk, model, gains, robot, start=start)
            assert run.stable, (name, observer_input, run.stop_reason)
            assert np.max(np.abs(run.d_hat_m_s)) < 2.5, (name, observer_input)
        if name != "kineticstoolkit_c3d/walk.c3d":  # the one walk slow enough to be followed
            # d_hat reaches its clamp and is held there (the degraded mode). The run used to
            # stop at the clamp; since the degraded mode the clamp persists 0.5 s and the run
            # then stops (or the person leaves the arm's reach during the ramp) on every walk
            # but cmu_131/131_02, which it follows through (3.3 s degraded in all).
            assert np.max(np.abs(literal.d_hat_m_s)) == D_HAT_LIMIT_M_S, name
            assert literal.degraded.any(), name
            assert literal.stable == (name == "cmu_131/131_02.bvh"), (name, literal.stop_reason)
