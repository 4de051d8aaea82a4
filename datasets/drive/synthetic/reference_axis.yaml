schema: mrba-tune/motor-model/1
structure: first-order
axis: rotary
sample_rate_hz: 500.0
channels:
  axis:
    parameters:
      inertia:
        value: 0.0002
        stderr: 0.0
        unit: kg m^2
        fixed: true
      input_gain:
        value: 0.02
        stderr: 0.0
        unit: N m/V
        fixed: true
      viscous_friction:
        value: 0.001
        stderr: 0.0
        unit: N m s/rad
        fixed: true
      coulomb_friction:
        value: 0.004
        stderr: 0.0
        unit: N m
        fixed: true
      torque_offset:
        value: 0.0002
        stderr: 0.0
        unit: N m
        fixed: true
    fit: {}
reference: REFERENCE_AXIS
