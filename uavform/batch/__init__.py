"""The batched lockstep engine (issue 11): many runs of one formation at once.

:func:`uavform.batch.pack.pack` turns validated scenarios into arrays,
:func:`uavform.batch.kernel.run_batch` runs them (compiled; :mod:`uavform.batch._jit` keys
its cache by every source it compiles), :mod:`uavform.batch.engine` reads the results back
as the scalar runner reports them.  The scalar runner (:mod:`uavform.app.runner`) stays the
reference: tests/batch hold the two to 1e-9.  Importing this package does not import numba.
"""

#: points of each run's |range error| series kept for envelope plots (both engines)
SERIES_POINTS = 200
