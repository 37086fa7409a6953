"""Many runs and what they produce.

=================  ==========================================================================
``batch``          batches of variations on the fused engine, sweep files and ``cdm-arm sweep``
``report``         plots and report.md of runs, comparisons and sweeps
``palette``        one colour and line style per controller, for reports and the viewer
=================  ==========================================================================

Output folders (atomic writes, one writer) are :mod:`cdm_arm.outdir`, on the ground floor,
since a single result saves itself with them.
"""
