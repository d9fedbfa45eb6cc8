# What if agent 7 reboots at t = 20 s while a gust pushes it? The paper's 10-agent
# formation (configs/paper-fig1.yaml) with a scenario (docs/missions.md#scenario):
#   swarm up configs/paper-fig1-reboot.yaml --lockstep --duration 35 --record reboot.mcap
name: paper-fig1-reboot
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
scenario:
  - {kind: restart, at: 20.0, duration: 2.0, agent: 7}   # SIGKILL at 20 s, a new process at 22 s
  - {kind: gust, at: 20.0, duration: 1.0, velocity: [0.3, 0.0], agents: [7]}   # 0.3 d/s for 1 s
