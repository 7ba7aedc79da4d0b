"""Files in and out: ``meshing`` (a scene's mesh from grids, gmsh shapes, surface generators or a
file), ``output`` (stats.json and surface series, written atomically; distributed values in input
order), ``png`` (what a render can show, and the drawing), ``run_folder`` (the per-frame durable
run folder: HDF5 frames, XDMF index, checkpoints), ``kept_frames`` (a run folder read back),
``usd_export`` (a run folder as one USD file), ``provenance`` (the commit that made a run),
``surface_export`` (a layer's surface for the next layer)."""
