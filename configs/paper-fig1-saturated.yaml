# The paper's 10-agent formation (configs/paper-fig1.yaml) with a speed limit, for runs
# with delay or loss. Its random start asks agent 4 for 175 d/s, 3.5 edge lengths per
# 50 Hz control period: the unsaturated sampled loop diverges under `--delay-ms 25
# --drop 0.1`. v_max = 5 keeps a period's step to 0.1 d (the limit `swarm validate`
# checks); saturation keeps the direction, so the equilibria are the paper's.
name: paper-fig1-saturated
d: 1.0
K: 20.0
kappa: 1.0
v_max: 5.0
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
