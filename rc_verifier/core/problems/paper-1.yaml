name: paper-1
description: >
  §5.1 Problem 1. A point mass moves freely on a plane under a constant but unknown
  force u along y; it must stay out of the square around (10, 0).
notes: >
  Defined as written. The text is inconsistent in three places, and we implement what is
  written: (1) the square is said to have width d = 0.5 (half-width 0.25), but g subtracts
  0.5, so g < 0 is the square of half-width 0.5; (2) "for t > 0.7, p_y is less than -0.5 and
  decreasing" contradicts u in [5, 15] > 0, which pushes p_y up; (3) with u up to 15, v_y leaves
  X = [-1, 2] within the horizon. The dynamics are linear, so the engine's re-check of the
  Lipschitz constants over the box the trajectories actually reach finds the same constants.
  The force is one constant input over the whole horizon: K = 1, δt = D_T = 0.7.
states: {p_x: [0, 15], v_x: [1, 3], p_y: [-1, 1], v_y: [-1, 2]}
initial: {p_x: 0.0, v_x: 2.0, p_y: 0.0, v_y: 1.0}
inputs: {u: [5, 15]}
dynamics: {p_x: v_x, v_x: 0, p_y: v_y, v_y: u}
dt: 0.7
horizon: 1
spec:
  always:
    outside_box: {coords: [p_x, p_y], center: [10, 0], half_width: 0.5}
eps: 0.2
mode: tree
plot: [p_x, p_y]
