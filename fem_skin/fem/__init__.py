"""The FEM problem: ``compat`` (the only module that knows the dolfinx version), ``mesh``
(``MeshData`` as read, ``SimMesh`` distributed), ``cellkin`` and ``element_hessians`` (per-cell
kinematics and projected element Hessians), ``problem`` (the UFL energies compiled once, residual
and Jacobian assembly), ``terms`` (the protocol of Python-layer terms beside the UFL energies)."""
