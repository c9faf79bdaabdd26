# Convergence of SPH on the 1D dam break (the README's first table):
#   shallowsim sweep benchmarks/sweep_dambreak_1d.yaml && shallowsim plot runs/sweep_dambreak_1d
case: dambreak_1d_sph
description: 1D dam break 10 m / 1 m, t = 30 s, 250 to 2000 particles, against Stoker
vary:
  particles.count: [250, 500, 1000, 2000]
reference: stoker
