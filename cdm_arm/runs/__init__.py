"""Many runs and what they produce.

=================  ==========================================================================
``variation``      one run of a batch: what it changes from the scenario (:class:`Variation`)
``batch``          batches of variations on the fused engine, in chunks, on a worker pool
``sweep``          sweep files (drawn variations), :func:`run_sweep` and ``cdm-arm sweep``
``sweep_report``   a sweep's summary statistics, tables and report
``figures``        the plots of runs, comparisons and sweeps (matplotlib, no pyplot)
``report``         report.md of runs and comparisons: tables, the paper's claims, gains
``palette``        one colour and line style per controller, for reports and the viewer
=================  ==========================================================================

Output folders (atomic writes, one writer) are :mod:`cdm_arm.outdir`, on the ground floor,
since a single result saves itself with them.
"""
