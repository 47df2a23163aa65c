"""lightgluestick-lab: training, ground truth, evaluation and benchmarks for :mod:`lightgluestick`.

The lab sits on top of the product and is never imported by it (``docs/lab.md``):

* :mod:`lightgluestick_lab.train`: homography pairs, the feature cache, losses, the loop, recipes,
  threshold calibration and line-path training from cached trunk states;
* :mod:`lightgluestick_lab.gt`: point and line ground truth from homographies and depth;
* :mod:`lightgluestick_lab.eval`: datasets, metrics, the homography and pose evaluations, the suite;
* :mod:`lightgluestick_lab.baselines`: the baseline matchers the evaluations compare against;
* :mod:`lightgluestick_lab.sampling`: random homographies for synthetic pairs;
* :mod:`lightgluestick_lab.bench`: benchmark tables (``python -m lightgluestick_lab.bench NAME``).

``lightgluestick train ...`` and ``lightgluestick eval ...`` come from :func:`lightgluestick_lab.cli.commands`,
registered in the ``lightgluestick.commands`` entry point group.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("lightgluestick-lab")
except PackageNotFoundError:  # a source checkout on sys.path, not installed
    __version__ = "0.1.0"
