# Every setting of the pipeline. Lengths in mm, angles in degrees, forces in N.
# Change one with `dvc exp run -S section.key=value`; each stage reads only its own sections.

# The objects: two watertight meshes each (STL, OBJ or PLY), in mm, in the object frame
# (origin at the centre of the base's bottom face, +z up through the material).
# Add an object by dropping its two meshes into data/ and naming them here.
objects:
  A:
    initial: data/objects/A_initial.stl
    target: data/objects/A_target.stl
  B:
    initial: data/objects/B_initial.stl
    target: data/objects/B_target.stl
  C:
    initial: data/objects/C_initial.stl
    target: data/objects/C_target.stl

prepare:
  n_points: 2048          # D: surface points per cloud (paper: fixed D)
  seed: 0                 # sampling seed; the same seed gives the same clouds
  oversample: 16          # uniform samples per kept point before farthest-point thinning
  roll_bounds_deg: [-25.0, 25.0]   # paper's parameter table
  pitch_bounds_deg: [-25.0, 25.0]  # paper's parameter table
  z_margin_mm: 0.5        # z range starts this far below the deepest plane touching the target
  tilt_grid: 21           # tilts per axis used to find the z range
  z_bounds_mm: {}         # optional per-object override, e.g. {A: [22.0, 31.0]}
