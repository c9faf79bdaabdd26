name: thacker_planar
description: Thacker's planar surface oscillating in a paraboloid basin (SWASHES 2D), a moving shoreline, exact; 3 periods
method: sph
time:
  end: 13.4571                  # three periods, 3 x 2 pi / omega with omega = sqrt(2 g h0) / a = 1.40071 1/s
  cfl: 0.4
  output_interval: 1.121425     # a quarter period
domain:
  rectangle: {x: [0, 4], y: [0, 4]}
particles:
  spacing: 0.02                 # about 7 900 particles in the water (a disc of radius 1 m)
bed: {type: paraboloid, center: [2, 2], depth: 0.1, radius: 1.0}   # z = -h0 (1 - r^2 / a^2)
initial:
  # w = eta h0 / a^2 (2 x' - eta) at t = 0 with eta = 0.5: the water is the disc of radius a about (2.5, 2)
  free_surface: {type: plane, point: [2, 2], value: -0.025, gradient: [0.1, 0.0]}
  velocity: [0.0, 0.700357]     # (u, v) = eta omega (-sin 0, cos 0)
reference: thacker              # eta from the initial plane, h0, a and the centre from the bed
