name: lane-keeping
description: >
  Realistic example: a vehicle's lateral offset e from the lane centre under a PD steering
  controller (gains kp, kd) and a gusting crosswind w (piecewise constant over 0.5 s); the
  vehicle must stay within 0.5 m of the centre for 1.5 s.
notes: >
  Lateral dynamics as a double integrator: de/dt = v, dv/dt = -kp e - kd v + w, with w the
  crosswind's lateral acceleration in m/s^2. The declared range |w| <= 3 is the envelope; the
  run-time bounds (DisturbanceBounds) choose a box inside it (default |w| <= 0.3).
  The vehicle starts 0.1 m off centre at zero lateral speed.
states: {e: [-1.5, 1.5], v: [-3, 3]}
initial: {e: 0.1, v: 0.0}
inputs:
  w: {range: [-3, 3], default: [-0.3, 0.3]}
params: {kp: 1.0, kd: 1.2}
dynamics:
  e: v
  v: -kp*e - kd*v + w
dt: 0.5
horizon: 3
spec:
  always:
    inside_box: {coords: [e], center: [0.0], half_width: 0.5}
eps: 0.2
mode: tree
plot: [e, v]
