name: cartpole
description: cart-pole with saturated LQR state feedback (|F| <= fmax via tanh) under a horizontal gust force w, piecewise constant over 0.5 s (10 segments)
states:
  p:
  - -3
  - 3
  v:
  - -4
  - 4
  th:
  - -0.6
  - 0.6
  om:
  - -3
  - 3
initial:
  p:
  - -0.05
  - 0.05
  v:
  - -0.05
  - 0.05
  th:
  - -0.02
  - 0.02
  om:
  - -0.02
  - 0.02
inputs:
  w:
    range:
    - -2
    - 2
    default:
    - -0.5
    - 0.5
params:
  g: 9.81
  mc: 1.0
  mp: 0.1
  l: 0.5
  fmax: 10.0
dynamics:
  p: v
  v: ((fmax*tanh(-(-1.0*p + -2.303*v + -31.894*th + -8.178*om)/fmax)) + w + mp*l*(om**2*sin(th) - ((g*sin(th) - cos(th)*((fmax*tanh(-(-1.0*p + -2.303*v + -31.894*th + -8.178*om)/fmax)) + w + mp*l*om**2*sin(th))/(mc
    + mp)) / (l*(4/3 - mp*cos(th)**2/(mc + mp))))*cos(th)))/(mc + mp)
  th: om
  om: (g*sin(th) - cos(th)*((fmax*tanh(-(-1.0*p + -2.303*v + -31.894*th + -8.178*om)/fmax)) + w + mp*l*om**2*sin(th))/(mc + mp)) / (l*(4/3 - mp*cos(th)**2/(mc + mp)))
dt: 0.5
horizon: 10
eps: 0.01
mode: tree
spec:
  always:
    inside_box:
      coords:
      - th
      center:
      - 0.0
      half_width:
      - 0.056
notes: 'half widths = 1.1 x the largest deviation found by simulating 4000 sampled trajectories (extreme gusts): [0.05095]'
