"""The accuracy study's mesh levels, knob settings and reference constants, shared by the study
(study.py) and its report (report.py)."""

COOK_FORCE, COOK_LINEAR_FORCE, COOK_STEPS = 0.5, 1e-3, 2
COOK_N, COOK_N_FULL, KNOB_N = [4, 8, 16, 32], [64], 16
COOK_LINEAR_N = [8, 16, 32, 64]        # linear membranes are cheap: one level finer
BETA, SLENDERNESS, CANTILEVER_STEPS = 4.0, 12, 4
CANTILEVER_K, CANTILEVER_K_FULL, KNOB_K = [1, 2, 3, 4], [6], 3
ELASTICA_TIP = 0.42516          # v/L at β = 4 (studies.md §2)
# The bicep generator meshes at min(h, 0.75 · local radius), so below 0.75 · tendon radius = 0.03
# h is the size everywhere (tendons included): the levels start at 0.03, ratio 4/3, uniform meshes.
BICEP_H, BICEP_H_FULL, KNOB_BICEP_H = [0.03, 0.0225, 0.016875], [0.01265625], 0.03
SWING_SUBSTEPS, SWING_SUBSTEPS_FULL = [1, 2, 4, 8], [16]
SWING = dict(length=1.0, height=0.1, dt=0.04, E=1e9, density=1000.0, g=9.81)
LOCKING_NU = [0.3, 0.45, 0.49, 0.499, 0.4999]
