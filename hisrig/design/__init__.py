"""Design optimisation and sensitivity analysis on the impedance model (thesis ch. 8).

* :mod:`~hisrig.design.dual`: forward-mode dual numbers (exact derivatives);
* :mod:`~hisrig.design.batch`: ride indices of many designs at once (vectorised over designs and
  frequencies);
* :mod:`~hisrig.design.objectives`: J1 ride comfort, J2 working space, J3 road holding and the
  roll-stiffness constraint;
* :mod:`~hisrig.design.plan`: the optimisation plan (design variables, sets, road, budget);
* :mod:`~hisrig.design.pareto`: Pareto fronts, utopia point, compromise and base points,
  hypervolume;
* :mod:`~hisrig.design.sensitivity`: single-parameter perturbations and normalised sensitivities;
* :mod:`~hisrig.design.optimise`: the optimiser (pymoo, the ``[optimise]`` extra) with
  checkpoints;
* :mod:`~hisrig.design.executor`: where batches run (in process, local processes, Dask);
* :mod:`~hisrig.design.report`: HTML, CSV, JSON and plots.

The pure parts (dual, batch, objectives, pareto, sensitivity) import only numpy and scipy and do no
I/O.
"""
