# The paper's set-up on the shipped data: identify the wheels from the synthetic MRBA drive logs,
# simulate the paper's gains (Q = diag(200, 200), R = I, beta = 1, 200/3, discrete LESO at 200 Hz)
# and the PID baseline on real and generated walks, tune both controllers on the training walks,
# check them on the held-out walks, export the gain file for ROS 2 and write the study report.
# Run with:  mrba-tune study studies/paper.yaml     (make demo)
# Paths are relative to this file.
name: paper
description: >-
  Wang, Yuan et al., Graceful User Following for Mobile Balance Assistive Robot: paper gains,
  PID baseline and tuned gains on the shipped walking trials.

drive:
  estimation:
    - ../datasets/drive/synthetic/estimation_1.csv
    - ../datasets/drive/synthetic/estimation_2.csv
    - ../datasets/drive/synthetic/estimation_3.csv
  validation:
    - ../datasets/drive/synthetic/validation_1.csv
    - ../datasets/drive/synthetic/validation_2.csv
  structure: first-order
  # Voltage and speed identify only ratios: fix the motor's torque constant (datasheet value).
  fix:
    left.input_gain: 1.42
    right.input_gain: 1.38

walking:
  # Tuning walks start from standing (generated scenario in all the paper's modes, CMU start-walk-stop).
  training:
    - ../datasets/walking/generated/scenario_30s_seed1.csv
    - ../datasets/walking/cmu_131/131_01.bvh
  # Held out: a longer generated scenario with another seed, the other CMU walk, and the three
  # lab trials that begin mid-stride (the robot starts at rest behind a walking person).
  holdout:
    - ../datasets/walking/generated/scenario_60s.csv
    - ../datasets/walking/cmu_131/131_02.bvh
    - ../datasets/walking/qualisys_c3d/Qualisys.c3d
    - ../datasets/walking/kineticstoolkit_c3d/walk.c3d
    - ../datasets/walking/opensim_trc/motion_capture_walk.trc

robot:
  controller_rate_hz: 200.0
  delay_samples: 0
  # The motor driver's speed loop (mrba_tune.plant.drive): our plausible commercial wheelchair drive,
  # 1 kHz, 60 rad/s, encoder speed, 24 V. studies/settings/paper.yaml holds the paper's.
  drive: default

simulation:
  # What the paper's gains' LESO is fed here: the command the base was given (their literal
  # reading, the computed v, is a row of the conditions table below). The tuned gains are
  # evaluated with their own input, the one the tuner kept (tuning.loop.observer_input: auto).
  observer_input: applied

tuning:
  objective:
    aggregation: mean
  sweep:
    # 48: with the margin floors of the safety check, 24 Latin-hypercube points of the PID's six
    # gains held no admissible start on the default drive
    sweep_points: 48
  loop:
    # what the tuned LESO is fed, as a design variable: each input tuned, the best kept
    observer_input: auto
  optimiser:
    starts: 1
    max_iterations: 60
    tolerance: 1.0e-3
  evaluation:
    folds: 2
    robustness_samples: 2
    delays: [0, 1, 2]
  seed: 0

export:
  node: mrba_user_following

# The paper's conditions, then one change at a time (the table of docs/results.md): the paper's gains and
# the tuned PID on walks that start stepping in place, and on walks that begin mid-stride.
conditions:
  stepping:
    - ../datasets/walking/generated/scenario_30s_seed1.csv
    - ../datasets/walking/generated/scenario_60s.csv
  mid_stride:
    - ../datasets/walking/qualisys_c3d/Qualisys.c3d
    - ../datasets/walking/kineticstoolkit_c3d/walk.c3d
    - ../datasets/walking/opensim_trc/motion_capture_walk.trc
