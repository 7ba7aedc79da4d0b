"""Surface geometry of triangle meshes, one algorithm per file (geometry-central's layout):
``surface`` (the animated kinematic surface and its validation), ``polygons`` (quads and n-gons
to triangles, with the face map back), ``closest_point`` (projection),
``raywalk`` (the I2 2D ray walk), ``transport`` (the unfolding walk), ``barycentric`` (the kernels,
tolerances, stop codes and ``WalkResult`` both walks share), ``geometry`` (normals, areas, mean
edge, rotations, smoothstep) and ``topology`` (edges, adjacency, incidence, boundary faces)."""
