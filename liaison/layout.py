"""The filter's state layout, defined once: sizes and offsets of the two-spacecraft state.

State order ``[r1, v1, r2, v2]``: position (km) and velocity (km/s) of spacecraft 1,
then of spacecraft 2, in the body-centred inertial frame of ``liaison.orbits``, so a
state is ``x : (12,) km, km/s`` and a bank of them ``(model, state) = (M, 12)``.

Sigma points (``liaison.ukf``): the ``N_SIGMA = 2 L_STATE`` non-central points are
ordered +column 0..11, -column 0..11 of the lower Cholesky factor. Because that factor
is lower-triangular, columns ``N_SC1_COLUMNS..11`` leave spacecraft 1's part equal to
the mean (exact, not an approximation), so each hypothesis has only ``N_SC1_POINTS``
distinct spacecraft-1 states to propagate but ``N_SC2_POINTS`` spacecraft-2 states.

Pure constants, no imports: ``liaison.ukf`` and the Numba kernels of
``liaison._kernels`` read them (Numba freezes module-level integers as compile-time
constants, so loops over them are unrolled as if they were literals). Numba's on-disk
cache keys on ``_kernels.py`` alone: after editing a value here, delete
``liaison/__pycache__`` or the cached kernels keep the old one.
"""

L_STATE = 12  # states per hypothesis: r1, v1, r2, v2 (km, km/s)
SC_STATE = 6  # states per spacecraft: r (km), v (km/s)
R1, V1, R2, V2 = 0, 3, 6, 9  # first index of each 3-vector in the state

N_SC1_COLUMNS = 6  # columns of the lower Cholesky factor that touch spacecraft 1
N_SIGMA = 2 * L_STATE  # non-central sigma points (+- each column): 24
N_SC1_POINTS = 1 + 2 * N_SC1_COLUMNS  # distinct spacecraft-1 sigma states: centre, +-6 columns = 13
N_SC2_POINTS = 1 + 2 * L_STATE  # spacecraft-2 sigma states: centre, +-12 columns = 25
N_POINTS = N_SC1_POINTS + N_SC2_POINTS  # propagated 6-states per hypothesis: 38
