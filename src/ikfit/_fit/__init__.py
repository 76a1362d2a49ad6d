"""The fit: options, problem, solvers, the scan and its driver. No names are imported here, so
that ``ikfit._fit.options`` (all a config needs) imports no JAX; each concept is a module:

- ``options``: ``SolverOptions`` (tolerances, cost terms, execution) -- numpy only;
- ``result``: ``FitResult``, what every method returns;
- ``channels``: which channels a fit varies (free, fixed, locked; the body root) and their limits;
- ``problem``: one frame's residual and exact Jacobian, and the optimistix solver for it;
- ``normal_lm``, ``schur_lm``: solvers composed from optimistix's parts (a frame; calibration's
  poses and subject together);
- ``robust``: the robust loss's reweighting;
- ``scan``: the compiled scan of per-frame solves over a chunk of rows, warm start carried;
- ``driver``: ``fit`` and ``fit_many``, one chunk loop with its retries for both, and the
  optimality test other solvers' answers are judged by;
- ``analytic``: the seed paper's closed-form solver (equations 10-17).
"""
