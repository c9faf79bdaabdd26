"""The Natural Volume Method (SPEC §3, source chapters 4, 6 and 7).

geometry.py       restricted Delaunay triangulation and clipped Voronoi cells
interpolation.py  natural-neighbour (Laplace / Sibson) interpolation by local Bowyer-Watson insertion
masscells.py      the deforming mass cells that carry the water volumes
seeding.py        nodes on the walls and an interior lattice
solver.py         NVMSolver: momentum on the Voronoi cells, walls, time step
"""
