# The 10-agent formation of Fig. 1 in Sugie, Anderson, Sun, Dong, "On a hierarchical
# control strategy for multi-agent formation without reflection", with the Henneberg
# sequence of section III-B and K = 20 as in its simulation (section IV), with every
# agent a disc of radius 0.1 d (docs/missions.md#bodies; docs/laws.md has the baseline).
name: paper-fig1-bodies
d: 1.0
K: 20.0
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
body:
  radius: 0.1
  margin: 0.05
