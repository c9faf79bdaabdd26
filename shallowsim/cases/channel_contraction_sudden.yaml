name: channel_contraction_sudden
description: NVM dam break 1.0 / 0.95 m at x = 100 where an 80 m channel steps down to 20 m (non-convex), 5 s
method: nvm
time:
  end: 5.0
  cfl: 0.5
  output_interval: 1.0
domain:
  polygon: [[0, -40], [100, -40], [100, -10], [200, -10], [200, 10], [100, 10], [100, 40], [0, 40]]
particles:
  count: 2490
initial:
  depth: {type: dam_break, position: 100.0, upstream: 1.0, downstream: 0.95, ramp: 10.0}
