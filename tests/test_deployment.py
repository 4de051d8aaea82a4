"""What was simulated is what runs: gain file -> load -> simulate, and the ROS 2 export of it,
reproduce the metrics of the in-memory gain set exactly (issue 6)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from mrba_tune.control.controller import Controller
from mrba_tune.control.gains import GainSet, PidGains, load_gains, save_gains
from mrba_tune.control.stability import bandwidth_to_beta
from mrba_tune.data.gait import generate_scenario
from mrba_tune.export.ros2 import export_gains, gains_from_ros2
from mrba_tune.plant.model import Plant
from mrba_tune.plant.robot import RobotConfig, nominal_motor_model
from mrba_tune.sim.closed_loop import simulate
from mrba_tune.sim.metrics import run_metrics


def _tuned_like(controller: str) -> GainSet:
    """A non-paper gain set of the kind the tuner writes (soft LQR, 40 rad/s observer)."""
    beta_x = bandwidth_to_beta(40.0, "discrete", 1 / 200)
    beta_y = bandwidth_to_beta(60.0, "discrete", 1 / 200)
    gains = GainSet(q=(8.3142800268, 5.3155637086), beta=(*beta_x, *beta_y))
    if controller == "pid":
        pid = PidGains(kp=(38.07, 22.5), ki=(37.7, 98.3), kd=(0.011, 0.013))
        gains = dataclasses.replace(gains, controller="pid", pid=pid)
    return gains


@pytest.mark.parametrize("controller", ["proposed", "pid"])
def test_gain_file_and_ros2_export_reproduce_the_simulated_metrics_exactly(
    tmp_path: Path, controller: str
) -> None:
    trajectory = generate_scenario(("stepping_in_place", "straight"), duration_s=8.0, seed=4)
    model = nominal_motor_model()
    gains = _tuned_like(controller)
    expected = run_metrics(simulate(trajectory, model, gains)).to_dict()

    gain_file = tmp_path / "gains.yaml"
    # The file records the robot's actuator (the model behind the default drive), as tune does.
    save_gains(gains, gain_file, actuator=Plant.build(model, RobotConfig()))
    loaded = load_gains(gain_file)
    assert run_metrics(simulate(trajectory, model, loaded)).to_dict() == expected

    ros2_file = tmp_path / "params.yaml"
    export_gains(gain_file, ros2_file, "ros2", node_name="mrba_user_following")
    from_ros2 = gains_from_ros2(ros2_file, "mrba_user_following")
    assert run_metrics(simulate(trajectory, model, from_ros2)).to_dict() == expected


def test_runtime_controller_from_the_file_steps_like_the_in_memory_one(tmp_path: Path) -> None:
    gains = _tuned_like("proposed")
    gain_file = tmp_path / "gains.yaml"
    save_gains(gains, gain_file, actuator=Plant.build(nominal_motor_model(), RobotConfig()))
    on_robot, in_memory = Controller.from_gain_file(gain_file), Controller.from_gains(gains)
    readings = [(0.5 + 0.01 * k, 0.02 * (-1) ** k) for k in range(50)]
    assert [on_robot.step(r) for r in readings] == [in_memory.step(r) for r in readings]
