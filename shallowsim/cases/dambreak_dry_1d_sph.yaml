name: dambreak_dry_1d_sph
description: 1D dam break 10 m onto a dry bed (Ritter) on a 1000 m line, 500 particles, 20 s; wet-dry front
method: sph
time:
  end: 20.0
  cfl: 0.4
  output_interval: 1.0
domain:
  interval: [0.0, 1000.0]  # the front (x0 + 2 sqrt(g hL) t = 896 m at 20 s) and the rarefaction stay clear of the walls
particles:
  spacing: 1.0             # the upstream half only: dry cells get no particle
initial:
  depth:
    type: dam_break
    position: 500.0
    upstream: 10.0
    downstream: 0.0
reference: ritter
