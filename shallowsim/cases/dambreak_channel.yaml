name: dambreak_channel
description: NVM dam break 1 m / 0.25 m (ramp 15 m) in a 2000 m x 80 m channel, ~10 000 nodes, 30 s; Stoker on the axis
method: nvm
time:
  end: 30.0
  cfl: 0.4
  output_interval: 5.0
domain:
  rectangle: {x: [0.0, 2000.0], y: [0.0, 80.0]}
particles:
  count: 10000          # hex lattice inside, nodes along every wall
initial:
  depth: {type: dam_break, position: 1000.0, upstream: 1.0, downstream: 0.25, ramp: 15.0}
reference: stoker
