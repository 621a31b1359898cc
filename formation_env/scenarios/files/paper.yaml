# The paper's task (section 4, Fig. 5), as the built-in scenario `paper`:
# our reconstruction (the README's "The paper scenario is our reconstruction").
name: paper
robots: 3
path:
  start: [1.0, 1.0, 0.0]          # x, y (m), heading (deg)
  speed: 0.3                      # m/s
  ramp: 3.0                       # s, every change of turn rate
  segments:
    - straight: {length: 9.0}
    - arc: {radius: 2.0, angle: 90.0}   # deg, + left
    - straight: {length: 9.0}
shapes:
  collateral: {family: collateral}
  sequential: {family: sequential}
formation:
  initial: collateral
  switches:
    - {start: 10.0, end: 24.0, shape: sequential}
    - {start: 44.0, end: 60.0, shape: collateral}
graph: chain                      # R2 SBOC on R1, R3 SSOC on R1 and R2
start:
  poses:                          # x, y (m), heading (deg)
    - [1.0, 1.0, 0.0]
    - [0.0, 3.0, 270.0]
    - [1.0, 0.0, 90.0]
obstacles:
  - [[2.5, 2.5], [10.5, 2.5], [10.5, 12.0], [2.5, 12.0]]   # the garden
