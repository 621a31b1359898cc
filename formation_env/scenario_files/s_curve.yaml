# The built-in scenario `s_curve` at its defaults: left then right 90-degree arcs of 4 m.
name: s_curve
robots: 3
path:
  speed: 0.3
  segments:
    - straight: {duration: 5.0}
    - arc: {radius: 4.0, angle: 90.0}
    - arc: {radius: 4.0, angle: -90.0}
    - straight: {duration: 5.0}
shapes:
  wedge: {family: wedge, spacing: 1.0}
start:
  noise: [0.3, 17.188733853924695]   # m, deg (0.3 rad)
