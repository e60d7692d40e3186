# Six agents of three sizes swap through the centre of a circle.
name: mixed_radii
description: six agents of radius 0.08-0.25 m swap through the centre of a 3 m circle
max_steps: 320
agents:
  - {start: [3.0, 0.0], goal: [-3.0, 0.0], radius: 0.25}
  - {start: [1.5, 2.598], goal: [-1.5, -2.598], radius: 0.08}
  - {start: [-1.5, 2.598], goal: [1.5, -2.598], radius: 0.15}
  - {start: [-3.0, 0.0], goal: [3.0, 0.0], radius: 0.25}
  - {start: [-1.5, -2.598], goal: [1.5, 2.598], radius: 0.08}
  - {start: [1.5, -2.598], goal: [-1.5, 2.598], radius: 0.15}
