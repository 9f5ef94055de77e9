"""The benchmark as a library: ``python benchmarks/run_benchmark.py`` is a thin wrapper over it.

Installed with the project (``pip install -e .`` puts ``benchmarks`` beside ``mpc_gym`` and
``agents``), so scripts and tests import it as ``benchmarks.suite``, never through ``sys.path``.

=============  ===============================================================================
module         contents
=============  ===============================================================================
``spec``       :class:`RunSpec` / :class:`Suite` (validated), the default and quick suites, track labels
``runner``     one run or task at a time (errors recorded, never raised), the worker processes
``core``       :func:`run_suite`: check, run everything (resumable, interruptible), write every output
``results``    results.json (version 1) / results.csv writers, the run log, the schema check
``report``     report.md: tables per plant and delay, generated summary sentences
``plots``      PNG plots: driven paths, cte and speed along s, delay sweep, overview
``highway``    the external check on highway-env's own racetrack-v0 with a delay wrapper
``media``      GIF of an MPC lap with its predicted path and reference drawn over it
``export``     copy a run's report and chosen plots to docs/
``cli``        the command line
=============  ===============================================================================
"""
