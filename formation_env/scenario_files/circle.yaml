# The built-in scenario `circle` at its defaults: a 5 s lead-in, one lap of radius 3 m.
name: circle
robots: 3
path:
  speed: 0.3
  segments:
    - straight: {duration: 5.0}
    - arc: {radius: 3.0, angle: 360.0}
shapes:
  collateral: {family: collateral, spacing: 1.0}
start:
  noise: [0.3, 17.188733853924695]   # m, deg (0.3 rad)
