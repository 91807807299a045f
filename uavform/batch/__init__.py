"""The batched lockstep engine (issue 11): many runs of one formation at once.

:func:`uavform.batch.pack.pack` turns validated scenarios into arrays,
:func:`uavform.batch.kernel.run_batch` runs them (compiled), :mod:`uavform.batch.results`
reads the results back as the scalar runner reports them.  The scalar runner
(:mod:`uavform.app.runner`) stays the reference: tests/batch hold the two to 1e-9.
"""
