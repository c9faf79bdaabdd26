name: stagnation
description: Lake at rest (free surface 21 m) over the strongly varying bed of Goutal & Maurel, 1500 m channel, 200 s
method: sph
time:
  end: 200.0
  cfl: 0.4
  output_interval: 20.0
domain:
  rectangle: {x: [0.0, 1500.0], y: [0.0, 20.0]}   # 1D variant: --set domain.interval=[0,1500]
particles:
  spacing: 2.5
bed:
  type: profile
  points: [[0, 0], [50, 20], [100, 2.5], [150, 5], [250, 5], [300, 3], [350, 5], [400, 5],
           [425, 7.5], [435, 8], [450, 9], [475, 9], [500, 9.1], [505, 9], [530, 9], [550, 6],
           [565, 5.5], [575, 5.5], [600, 5], [650, 4], [700, 3], [750, 3], [800, 2.3], [820, 2],
           [900, 1.2], [950, 0.4], [1000, 0], [1500, 0]]
initial:
  free_surface: 21.0
sph:
  initial_mass: fit        # masses fitted so the summed depth is 21 - z at every particle
reference: lake_at_rest
