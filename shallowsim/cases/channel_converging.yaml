name: channel_converging
description: NVM dam break 1 m / 0.25 m in a channel narrowing linearly from 80 m to 40 m over 2000 m, 30 s
method: nvm
time:
  end: 30.0
  cfl: 0.4
  output_interval: 5.0
domain:
  polygon: [[0, -40], [2000, -20], [2000, 20], [0, 40]]   # widths not given by the source (SPEC §5)
particles:
  count: 10760
initial:
  depth: {type: dam_break, position: 1000.0, upstream: 1.0, downstream: 0.25, ramp: 15.0}
