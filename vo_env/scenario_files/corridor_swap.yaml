# Four agents swap ends of a corridor in two lanes; two movers walk the corridor head-on.
name: corridor_swap
description: four agents swap the ends of a corridor while two movers walk it the other way
reference_duration: 8
max_steps: 260
agents:
  - {start: [-5, 0.4], goal: [5, 0.4], radius: 0.15}
  - {start: [-5, -0.4], goal: [5, -0.4], radius: 0.15}
  - {start: [5, 0.4], goal: [-5, 0.4], radius: 0.15}
  - {start: [5, -0.4], goal: [-5, -0.4], radius: 0.15}
obstacles:
  - {start: [-2, 1.5], velocity: [0.4, -0.15], radius: 0.2}
  - {start: [2, -1.5], velocity: [-0.4, 0.15], radius: 0.2}
