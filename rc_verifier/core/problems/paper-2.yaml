name: paper-2
description: >
  §5.1 Problem 2. The autonomous system dy/dt = 0.2 y sin(t^2) with time carried as a
  state; y(0) is unknown in [0, 0.1]. Safe if |y(9) - 1| > 0.5.
notes: >
  Defined as written; there is no input to switch, so the horizon D_T = 9 is one segment
  (K = 1, δt = 9). The paper considers ε = 0.5 first, then 0.05; the default is 0.05.
states: {y: [0, 2], t: [0, 10]}
initial: {y: [0, 0.1], t: 0}
dynamics: {y: 0.2*y*sin(t**2), t: 1}
dt: 9
horizon: 1
spec:
  final:
    outside_box: {coords: [y], center: [1.0], half_width: 0.5}
eps: 0.05
mode: tree
plot: [t, y]
