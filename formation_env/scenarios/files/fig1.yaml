# The six-robot formation of the paper's Fig. 1, as the built-in scenario `fig1`.
# Our reconstruction: the paper's text gives six robots, SBOC and SSOC
# followers and the pattern G_i = LF(R_j -> R_i (R_i+1)) (each follower's
# leaders are one robot or two consecutive ones); the offsets, the path and
# the switch times below are ours.
name: fig1
robots: 6
path:
  start: [0.0, 0.0, 0.0]
  speed: 0.25
  segments:
    - straight: {length: 5.0}
    - arc: {radius: 5.0, angle: 90.0}
    - straight: {length: 4.0}
    - arc: {radius: 5.0, angle: -90.0}
    - straight: {length: 5.0}
shapes:
  triangle:                       # R1 ahead, two rows behind it
    offsets: [[-1.0, 0.8], [-1.0, -0.8], [-2.0, 1.6], [-2.0, 0.0], [-2.0, -1.6]]
  column:                         # a double file, R6 at the tail
    offsets: [[-1.0, 0.5], [-1.0, -0.5], [-2.0, 0.5], [-2.0, -0.5], [-3.0, 0.0]]
formation:
  initial: triangle
  switches:
    - {start: 15.0, end: 27.0, shape: column}
    - {start: 75.0, end: 87.0, shape: triangle}
graph:                            # leaders of R2..R6, numbered from 1
  - [1]        # R2: SBOC on R1
  - [1, 2]     # R3: SSOC on R1, R2
  - [2]        # R4: SBOC on R2
  - [2, 3]     # R5: SSOC on R2, R3
  - [3]        # R6: SBOC on R3
start:
  poses:                          # "randomly placed at the beginning"
    - [0.0, 0.0, 0.0]
    - [-1.5, 1.5, -30.0]
    - [-0.5, -1.6, 45.0]
    - [-3.0, 2.4, 0.0]
    - [-2.6, 0.3, 20.0]
    - [-3.4, -2.5, 60.0]
