name: quadrotor12
description: ARCH QUAD20 quadrotor (12 states) climbing to x3 = 1 under gusts w1, w2, w3 on its three translational velocity axes, piecewise constant over 0.5 s (10 segments)
states:
  x1:
  - -6
  - 6
  x2:
  - -6
  - 6
  x3:
  - -1.5
  - 2.0
  x4:
  - -1.2
  - 1.2
  x5:
  - -1.2
  - 1.2
  x6:
  - -4
  - 2
  x7:
  - -0.5
  - 0.5
  x8:
  - -0.5
  - 0.5
  x9:
  - -0.5
  - 0.5
  x10:
  - -1
  - 1
  x11:
  - -1
  - 1
  x12:
  - -1
  - 1
initial:
  x1:
  - -0.05
  - 0.05
  x2:
  - -0.05
  - 0.05
  x3:
  - -0.05
  - 0.05
  x4:
  - -0.05
  - 0.05
  x5:
  - -0.05
  - 0.05
  x6:
  - -0.05
  - 0.05
  x7: 0
  x8: 0
  x9: 0
  x10: 0
  x11: 0
  x12: 0
params:
  g: 9.81
  m: 1.4
  Jx: 0.054
  Jy: 0.054
  Jz: 0.104
  u1: 1.0
  u2: 0.0
  u3: 0.0
dynamics:
  x1: cos(x9)*cos(x8)*x4 + (sin(x7)*cos(x9)*sin(x8) - cos(x7)*sin(x9))*x5 + (cos(x7)*cos(x9)*sin(x8) + sin(x7)*sin(x9))*x6
  x2: sin(x9)*cos(x8)*x4 + (sin(x7)*sin(x9)*sin(x8) + cos(x7)*cos(x9))*x5 + (cos(x7)*sin(x9)*sin(x8) - sin(x7)*cos(x9))*x6
  x3: sin(x8)*x4 - sin(x7)*cos(x8)*x5 - cos(x7)*cos(x8)*x6
  x4: x12*x5 - x11*x6 - g*sin(x8) + w1
  x5: x10*x6 - x12*x4 + g*sin(x7)*cos(x8) + w2
  x6: x11*x4 - x10*x5 + g*cos(x7)*cos(x8) - ((m*g - 10*(x3 - u1)) + 3*x6)/m + w3
  x7: x10 + sin(x8)*(sin(x7)/cos(x8)*x11 + cos(x7)/cos(x8)*x12)
  x8: cos(x7)*x11 - sin(x7)*x12
  x9: sin(x7)/cos(x8)*x11 + cos(x7)/cos(x8)*x12
  x10: (Jy - Jz)/Jx*x11*x12 + (-(x7 - u2) - x10)/Jx
  x11: (Jz - Jx)/Jy*x10*x12 + (-(x8 - u3) - x11)/Jy
  x12: '0'
dt: 0.5
horizon: 10
spec:
  always:
    expr: 1.4114 - x3
eps: 0.01
mode: tree
inputs:
  w1:
    range:
    - -1
    - 1
    default:
    - -0.1
    - 0.1
  w2:
    range:
    - -1
    - 1
    default:
    - -0.1
    - 0.1
  w3:
    range:
    - -1
    - 1
    default:
    - -0.1
    - 0.1
notes: 'spec bound = 1.1 x the largest x3 found by simulating 4000 sampled trajectories (extreme gusts): 1.2831'
