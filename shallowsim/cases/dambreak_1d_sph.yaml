name: dambreak_1d_sph
description: 1D dam break 10 m / 1 m on a 1000 m line, 1000 particles, 30 s; Stoker's analytic solution (SPEC §5)
method: sph
time:
  end: 30.0
  cfl: 0.4                 # the source ran a fixed dt of 0.02 s: --set time.dt=0.02
  output_interval: 1.0
domain:
  interval: [0.0, 1000.0]  # walls at both ends; the waves stay clear of them until t = 30 s
particles:
  count: 1000
initial:
  depth:
    type: dam_break
    position: 500.0
    upstream: 10.0
    downstream: 1.0
reference: stoker
# sph: {preset: source} reproduces the source's own scheme (fixed l = 2 dx, truncated Gaussian, ...)
