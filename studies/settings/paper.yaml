# The paper's conditions, as a settings preset for `mrba-tune simulate --settings` (and tune,
# analyse): Wang, Yuan et al., Graceful User Following for Mobile Balance Assistive Robot.
#   - drive `paper`: a near-ideal velocity-controlled base (1 kHz speed loop, 200 rad/s, exact
#     speed estimate, no voltage saturation): the paper describes no drive and no voltage limit
#     in its simulation;
#   - the LESO fed the v the law computed (eq. 14 read literally);
#   - no computation delay; 200 Hz; the robot starts at rest behind a person who steps in place
#     (the generated scenarios begin that way, as the paper's walks do).
# Everything else (arm, encoders, wheel geometry) is the toolkit's default robot.
robot:
  controller_rate_hz: 200.0
  delay_samples: 0
  drive: paper
simulation:
  observer_input: command
  start: rest
