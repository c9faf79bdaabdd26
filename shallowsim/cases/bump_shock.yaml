name: bump_shock
description: Steady flow over the parabolic bump (25 m, 0.1 m), transcritical with a hydraulic jump near x = 11.67 m, q = 0.18 m^2/s, outflow depth 0.33 m, 200 s
method: sph              # or --method nvm: solved as a channel 4 spacings wide
time:
  end: 200.0
  cfl: 0.4
  output_interval: 10.0
domain:
  interval: [0.0, 25.0]  # the 25 m x 1 m channel of SPEC §5 as a line; edge 0 is x = 0, edge 1 x = 25
  boundaries:
    - {edges: [0], kind: inflow, discharge: 0.18}
    - {edges: [1], kind: outflow, depth: 0.33}
particles:
  spacing: 0.1
bed: {type: bump, center: 10.0, height: 0.2, half_width: 2.0}   # z = 0.2 - 0.05 (x - 10)^2 on 8..12
initial:
  free_surface: 0.33
  velocity: [0, 0]
reference: {type: bump, flow: shock}
