name: dambreak_channel_sph
description: 2D dam break 10 m / 1 m in a 1000 m x 75 m channel, 10 080 particles, 30 s; Stoker along the axis
method: sph
time:
  end: 30.0
  cfl: 0.4
  output_interval: 2.0
domain:
  rectangle: {x: [0.0, 1000.0], y: [0.0, 75.0]}   # all four edges are slip walls
particles:
  count: 10080
  layout: square
initial:
  depth:
    type: dam_break
    position: 500.0
    upstream: 10.0
    downstream: 1.0
reference: stoker
