name: dambreak_dry_channel_sph
description: 2D dam break 10 m onto a dry bed (Ritter) in a 1000 m x 20 m channel, 2 500 particles, 20 s
method: sph
time:
  end: 20.0
  cfl: 0.4
  output_interval: 2.0
domain:
  rectangle: {x: [0.0, 1000.0], y: [0.0, 20.0]}   # slip walls; the flow stays one-dimensional
particles:
  spacing: 2.0
  layout: square
initial:
  depth:
    type: dam_break
    position: 500.0
    upstream: 10.0
    downstream: 0.0
reference: ritter
