# Three agents: 1 leads, 2 keeps distance d to 1, 3 closes a counter-clockwise triangle.
name: triangle
d: 1.0
K: 20.0
triangles:
  - [1, 2, 3]
initial:
  seed: 0
  box: [-1.5, -1.5, 1.5, 1.5]
