# Two agents cross at right angles while a non-cooperative mover cuts the corner.
# vo-env evaluate --policy vo-mpc --scenario-file crossing.yaml --episodes 10
name: crossing
description: two agents crossing at right angles, one mover cutting through the crossing
dt: 0.05
reference_duration: 10
max_steps: 300
agents:
  - {start: [-4, 0], goal: [4, 0], radius: 0.1}
  - {start: [0, -4], goal: [0, 4]}
obstacles:
  - {start: [2, 2], velocity: [-0.5, -0.5], radius: 0.2}
