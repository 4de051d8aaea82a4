schema: mrba-tune/motor-model/1
structure: first-order
axis: rotary
sample_rate_hz: 200.0
channels:
  left:
    parameters:
      inertia:
        value: 0.78
        stderr: 0.0
        unit: kg m^2
        fixed: true
      input_gain:
        value: 1.42
        stderr: 0.0
        unit: N m/V
        fixed: true
      viscous_friction:
        value: 3.1
        stderr: 0.0
        unit: N m s/rad
        fixed: true
      coulomb_friction:
        value: 1.5
        stderr: 0.0
        unit: N m
        fixed: true
      torque_offset:
        value: 0.3
        stderr: 0.0
        unit: N m
        fixed: true
    fit: {}
  right:
    parameters:
      inertia:
        value: 0.75
        stderr: 0.0
        unit: kg m^2
        fixed: true
      input_gain:
        value: 1.38
        stderr: 0.0
        unit: N m/V
        fixed: true
      viscous_friction:
        value: 3.0
        stderr: 0.0
        unit: N m s/rad
        fixed: true
      coulomb_friction:
        value: 1.4
        stderr: 0.0
        unit: N m
        fixed: true
      torque_offset:
        value: -0.25
        stderr: 0.0
        unit: N m
        fixed: true
    fit: {}
reference: REFERENCE_WHEELS
