# An example of a user's scenario: five robots patrol round three waypoints,
# switching from a wedge to a column for the tight corner and back.
name: patrol
robots: 5
path:
  start: [0.0, 0.0, 0.0]
  speed: 0.25
  ramp: 3.0
  segments:
    - straight: {length: 3.0}
    - waypoints:
        radius: 4.0
        points: [[14.0, 5.0], [16.0, 15.0], [2.0, 13.0]]
shapes:
  wedge: {family: wedge, spacing: 0.9}
  column: {family: sequential, spacing: 0.9}
formation:
  initial: wedge
  switches:
    - {start: 40.0, end: 52.0, shape: column}
    - {start: 80.0, end: 92.0, shape: wedge}
graph: [[1], [1, 2], [2], [2, 3]]
start:
  noise: [0.3, 15.0]              # m, deg
obstacles:
  - [[6.0, 5.0], [10.0, 5.0], [10.0, 9.0], [6.0, 9.0]]
realism:
  pose_noise: [0.0, 0.02]         # drawn every episode, m and rad
  delay: 1                        # steps
