name: beach_runup_sph
description: 1D dam break (1 m / still water 0.5 m) whose bore runs up a 1/20 beach and back down, dry shoreline, 40 s
method: sph
time:
  end: 40.0
  cfl: 0.4
  output_interval: 0.5
domain:
  interval: [0.0, 200.0]
particles:
  spacing: 0.5
bed:                       # flat to x = 100, then rising at 1/20 to 5 m at the far wall
  type: profile
  points: [[0, 0], [100, 0], [200, 5]]
initial:
  free_surface:            # depth = max(eta - bed, 0): still water 0.5 m meets the beach at x = 110
    type: dam_break
    position: 50.0
    upstream: 1.0
    downstream: 0.5        # 0: a dry beach, where the front runs up exactly 2 x upstream (see README)
sph:
  beta: 2.0                # Monaghan's quadratic viscosity: the light particles of the thin backwash
                           # collide with heavier water; without it they can merge (dt collapses at 0.25 m)
