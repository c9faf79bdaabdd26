name: channel_contraction_slight
description: NVM dam break 1.0 / 0.95 m at x = 50 in a 200 m channel narrowing from 80 m to 60 m after x = 100, 5 s
method: nvm
time:
  end: 5.0
  cfl: 0.5
  output_interval: 1.0
domain:
  polygon: [[0, -40], [100, -40], [200, -30], [200, 30], [100, 40], [0, 40]]
particles:
  count: 7490
initial:
  depth: {type: dam_break, position: 50.0, upstream: 1.0, downstream: 0.95}   # dam and depths not given by the source (SPEC §5)
