name: paper-4
description: >
  §5.1 Problem 4. The UAV of Problem 3 is an evader; an open-loop pursuer at
  (8.61, 0.46 t) captures it if ‖(x, y) - (p_x, p_y)‖∞ < 1.0 at some t within 10 s.
  The pursuer's plan is verified if capture happens under every disturbance.
notes: >
  Defined as written: g = max over t of (1 - ‖(x, y) - (8.61, 0.46 t)‖∞), so g < 0 when no
  capture happens. The pursuer is a known function of time, not a state: the RC inequality is
  that of Problem 3, and more pursuers would not change the cost, as the paper says.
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
  eventually:
    inside_box: {coords: [x, y], center: ["8.61", "0.46*time"], half_width: 1.0}
eps: 0.5
mode: grid
plot: [x, y]
