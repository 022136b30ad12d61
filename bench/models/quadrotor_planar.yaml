name: quadrotor_planar
description: planar quadrotor hovering at the origin, LQR with thrust and torque saturation (tanh), gusts wx, wz (accelerations) piecewise constant over 0.5 s (8 segments)
states:
  x:
  - -2
  - 2
  z:
  - -2
  - 2
  th:
  - -1
  - 1
  vx:
  - -3
  - 3
  vz:
  - -3
  - 3
  om:
  - -4
  - 4
initial:
  x:
  - -0.05
  - 0.05
  z:
  - -0.05
  - 0.05
  th:
  - -0.02
  - 0.02
  vx:
  - -0.05
  - 0.05
  vz:
  - -0.05
  - 0.05
  om:
  - -0.02
  - 0.02
inputs:
  wx:
    range:
    - -2
    - 2
    default:
    - -0.5
    - 0.5
  wz:
    range:
    - -2
    - 2
    default:
    - -0.5
    - 0.5
params:
  g: 9.81
  m: 1.0
  I: 0.02
  tr: 4.0
  qr: 0.5
dynamics:
  x: vx
  z: vz
  th: om
  vx: -(m*g + tr*tanh(-((-0.0)*x + (1.0)*z + (0.0)*th + (-0.0)*vx + (1.732)*vz + (-0.0)*om)/tr))*sin(th)/m + wx
  vz: (m*g + tr*tanh(-((-0.0)*x + (1.0)*z + (0.0)*th + (-0.0)*vx + (1.732)*vz + (-0.0)*om)/tr))*cos(th)/m - g + wz
  om: (qr*tanh(-((-0.316)*x + (-0.0)*z + (1.986)*th + (-0.478)*vx + (-0.0)*vz + (0.424)*om)/qr))/I
dt: 0.5
horizon: 8
eps: 0.01
mode: tree
spec:
  always:
    inside_box:
      coords:
      - x
      - z
      center:
      - 0.0
      - 0.0
      half_width:
      - 0.3663
      - 0.5491
notes: 'half widths = 1.1 x the largest deviation found by simulating 4000 sampled trajectories (extreme gusts): [0.33304, 0.49915]'
