name: paper-3
description: >
  §5.1 Problem 3. Kinematic UAV with nominal inputs v0 = 1, w0 = 0.1 and bounded
  piecewise-constant disturbances (δt = 2 s); it must be within 1.0 (infinity norm) of
  the goal (8.41, 4.60) at t = 10 s.
notes: >
  Defined as written: five disturbance segments of 2 s, start (0, 0, 0), g = 1 - ‖(x, y) -
  goal‖∞ at t = 10 (unsafe if the distance exceeds 1.0). The paper uses the state-space
  discretization (grid) for this problem.
states: {x: [0, 10], y: [0, 5], theta: [0, 6.283185307179586]}
initial: {x: 0, y: 0, theta: 0}
inputs: {v: [-0.01, 0.01], w: [-0.001, 0.001]}
params: {v0: 1.0, w0: 0.1}
dynamics:
  x: (v0 + v)*cos(theta)
  y: (v0 + v)*sin(theta)
  theta: w0 + w
dt: 2
horizon: 5
spec:
  final:
    inside_box: {coords: [x, y], center: [8.41, 4.60], half_width: 1.0}
eps: 0.5
mode: grid
plot: [x, y]
