name: cylindrical
description: NVM cylindrical dam break, column of radius 5 m, 1.0 m in 0.95 m, 100 m square, polar layout, 5 s
method: nvm
time:
  end: 5.0
  cfl: 0.4
  output_interval: 1.0
domain:
  rectangle: {x: [-50.0, 50.0], y: [-50.0, 50.0]}
particles:
  count: 10000
  layout: polar          # rings around the column: the source's "adapted" layout
  center: [0.0, 0.0]
initial:
  depth: {type: column, center: [0.0, 0.0], radius: 5.0, inside: 1.0, outside: 0.95}
reference: radial     # the 1D radial finite-volume solution of this column (errors in summary.json)
