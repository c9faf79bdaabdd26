name: channel_diverging
description: NVM dam break 1 m / 0.25 m in a channel widening linearly from 40 m to 80 m over 2000 m, 30 s
method: nvm
time:
  end: 30.0
  cfl: 0.4
  output_interval: 5.0
domain:
  polygon: [[0, -20], [2000, -40], [2000, 40], [0, 20]]   # the converging channel mirrored: deep water in the narrow part
particles:
  count: 10760
initial:
  depth: {type: dam_break, position: 1000.0, upstream: 1.0, downstream: 0.25, ramp: 15.0}
