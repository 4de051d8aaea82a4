"""mrba_tune: from raw logs to tuned, deployable controller gains for a Mobile Robotic Balance
Assistant (MRBA), after Wang, Yuan et al., "Graceful User Following for Mobile Balance Assistive
Robot in Daily Activities Assistance".

The pipeline, one module a step, in the order the data flows::

    drive logs (logs) -> identification -> motor model (motor_model) -> validation
                                               |
    walking trajectories (trajectories, gait) -> closed loop (closed_loop) <- controller + gains
          arm kinematics (arm), observer and control law (controller), metrics, stability
                                               |
                                  tuning -> gain file (gains) -> robot (export)
                                               |
                                        report (HTML, PDF)

A study file (``study``) names the data and settings of the whole chain, so one command reruns it.
Every arrow is a file a user can keep. SI units inside; conversions only at the boundary.

``import mrba_tune`` is cheap: CasADi, matplotlib and the file readers are imported inside the
functions that use them.
"""

__version__ = "0.1.0"
