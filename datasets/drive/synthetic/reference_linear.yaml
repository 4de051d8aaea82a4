schema: mrba-tune/motor-model/1
structure: first-order
axis: linear
sample_rate_hz: 1000.0
channels:
  axis:
    parameters:
      inertia:
        value: 2.0
        stderr: 0.0
        unit: kg
        fixed: true
      input_gain:
        value: 5.0
        stderr: 0.0
        unit: N/V
        fixed: true
      viscous_friction:
        value: 10.0
        stderr: 0.0
        unit: N s/m
        fixed: true
      coulomb_friction:
        value: 1.5
        stderr: 0.0
        unit: N
        fixed: true
      torque_offset:
        value: 0.2
        stderr: 0.0
        unit: N
        fixed: true
    fit: {}
reference: REFERENCE_LINEAR
