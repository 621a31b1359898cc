# The built-in scenario `straight` at its defaults: a wedge of three on a line.
name: straight
robots: 3
duration: 60.0
path:
  speed: 0.3
  segments:
    - straight: {duration: 60.0}
shapes:
  wedge: {family: wedge, spacing: 1.0}
start:
  noise: [0.3, 17.188733853924695]   # m, deg (0.3 rad)
