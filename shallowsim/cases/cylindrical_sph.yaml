name: cylindrical_sph
description: Cylindrical dam break, 2.5 m column (radius 2.5 m) in 0.5 m water, 40 m x 40 m, 200 x 200 particles, 3.5 s
method: sph
time:
  end: 3.5
  cfl: 0.4
  output_times: [0.4, 1.5, 2.5, 3.5]   # the source's snapshots
domain:
  rectangle: {x: [-20.0, 20.0], y: [-20.0, 20.0]}
particles:
  count: 40000
  layout: square
initial:
  depth:
    type: column
    center: [0.0, 0.0]
    radius: 2.5            # the source text says 0.5 m; 2.5 m is the usual form of this test (SPEC §5)
    inside: 2.5
    outside: 0.5
