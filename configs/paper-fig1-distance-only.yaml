# The paper's 10-agent formation and start (configs/paper-fig1.yaml) under distance-only
# control: each agent descends its distance potentials alone, with no signed-area term, so
# triangles may end flipped (docs/laws.md).
name: paper-fig1-distance-only
d: 1.0
K: 20.0         # unused by this law
law: distance_only
kappa: 1.0
v_max: null
triangles:
  - [1, 2, 3]    # root: 1 leads, 2 keeps distance to 1, 3 closes the triangle
  - [3, 2, 5]
  - [5, 2, 4]
  - [3, 5, 6]
  - [5, 4, 8]
  - [6, 5, 9]
  - [8, 4, 7]
  - [6, 9, 10]
extra_edges:
  - [8, 9]       # closes the ninth clique (5, 8, 9); no agent controls it
initial:
  seed: 1
  box: [-1.0, -1.0, 3.0, 3.0]
rate_hz: 50
plant_hz: 200
