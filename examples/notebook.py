# %% [markdown]
# # mrba_tune from Python: identify -> validate -> simulate -> tune -> plot
#
# A percent-format script: run it as it is (`python examples/notebook.py`, a couple of
# minutes on 2 cores) or open it as a notebook (VS Code, Spyder, or Jupyter with jupytext).
# It uses the shipped synthetic drive logs (simulated from known wheels) and two walks, and
# writes its files under `reports/notebook/` (not tracked).

# %%
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files, not windows; drop this line in a notebook
import matplotlib.pyplot as plt
import pandas as pd

import mrba_tune as mt
from mrba_tune.data.gait import generate_scenario

ROOT = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd()
DATA = ROOT / "datasets"
OUT = ROOT / "reports" / "notebook"
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# ## Drive logs and identification
# A drive log is a table: `time` [s], then `voltage_<wheel>` [V] and `velocity_<wheel>`
# [rad/s] for each wheel. A pandas DataFrame gets the same checks as a file (steady rate, no
# gaps, no NaN, enough samples). Voltage and speed identify only ratios, so one parameter per
# wheel is fixed: the motors' torque constants from the datasheet.

# %%
estimation = pd.read_csv(DATA / "drive/synthetic/estimation_1.csv")
log = mt.read_drive_log(estimation)
model = mt.identify([log], fix={"left.input_gain": 1.42, "right.input_gain": 1.38})
print(model.success, model.message, f"{model.nfev} residual evaluations, cost {model.cost:.4g}")
for name, value in zip(model.covariance_names, model.x, strict=True):
    print(f"  {name} = {value:.6g}")
mt.save_model(model, OUT / "model.yaml")

# %% [markdown]
# ## Validation on a held-out log
# Free-run and 20-step-ahead fit, and the residual tests (whiteness, cross-correlation with
# the voltage).

# %%
check = mt.validate(model, [mt.read_drive_log(DATA / "drive/synthetic/validation_1.csv")])
print("residual tests passed:", check.passed)
for channel in check.channels:
    print(f"  {channel.channel}: free run {channel.fit_percent_free_run:.2f} %")

# %% [markdown]
# ## The closed loop with the paper's gains
# The paper's gains (Q = diag(200, 200), R = I, discrete LESO at 200 Hz) on a generated
# 30 s walk, on the built-in robot (the `default` drive: 60 rad/s speed loop, 24 V). The LESO
# is fed the command the base was given (`applied`): fed the computed v, as the paper reads
# literally, it winds up when the 24 V drive saturates (docs/results.md, "The paper's conditions").
# `compare=True` would run the PID baseline procedure next to it (a grid search: minutes).

# %%
walk = mt.load_trajectory(DATA / "walking/generated/scenario_30s_seed1.csv")
result = mt.simulate(model, [walk], gains=mt.paper_gains(observer_input="applied"))
(run,) = result.results
print(f"  {run.trajectory}: stable {run.stable}, {run.samples} samples")

# %% [markdown]
# ## Tuning
# A small budget so that this runs in a minute or two: the study (`make demo`) uses more.
# The status says how the optimiser ended; a gain set that fails the safety check is never
# returned.

# %%
training = generate_scenario(("stepping_in_place", "straight", "turning"), duration_s=12.0, seed=3)
holdout = mt.load_trajectory(DATA / "walking/kineticstoolkit_c3d/walk.c3d")
tuned = mt.tune(
    model,
    [training],
    holdout=[holdout],
    config={
        "sweep": {"sweep_points": 24, "workers": 1},  # fewer may leave no safe PID candidate
        "optimiser": {"starts": 1, "max_iterations": 5},
        "evaluation": {"folds": 0, "robustness_samples": 1, "delays": [0]},
        "seed": 1,
    },
)
print("tuning:", tuned.status, "-", tuned.message)
mt.save_gains(tuned.gains, OUT / "gains.yaml")
controller = mt.Controller.from_gain_file(OUT / "gains.yaml")  # what the robot runs
print("first command:", controller.step_pose(0.52, 0.0, t_s=0.0))

# %% [markdown]
# ## Plots
# Every result draws itself into a matplotlib Axes (given, or a new figure's) and returns it.

# %%
figure, axes = plt.subplots(2, 2, figsize=(11, 8), layout="constrained")
model.plot(axes[0, 0])
check.plot(axes[0, 1])
result.plot(axes[1, 0])
tuned.plot(axes[1, 1])
figure.savefig(OUT / "notebook.png", dpi=100)
print("figure written to", OUT / "notebook.png")
