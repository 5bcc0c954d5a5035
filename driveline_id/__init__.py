"""drvid: driveline parameter identification and control for heavy trucks.

The method is Pettersson (1996), *Driveline Modeling and Principles for Speed
Control and Gear-Shift Control*; equation numbers in docstrings refer to it.

The Python API (:mod:`driveline_id.api`, docs/api.md) is imported on first use, so
that ``import driveline_id`` stays fast:

>>> import driveline_id as drv
>>> fit = drv.fit("data/trial1.csv")                   # doctest: +SKIP
>>> fit.parameters                                     # doctest: +SKIP

``validate`` and ``diagnose`` are also the names of modules of this package, so
they are called as ``driveline_id.api.validate`` and ``driveline_id.api.diagnose``
(or as methods of a model: ``fit.validate(...)``, ``fit.diagnose(...)``).
"""

import os as _os

__version__ = "0.1.0"

# The driveline's matrices are small, so threaded BLAS gains nothing and contends with
# the worker processes of fit-batch and diagnose: a 1200 x 22 least-squares solve took
# 42 ms with two OpenBLAS threads on a busy 2-core machine and 0.8 ms with one. Set
# before numpy is first imported; a value the user set is kept.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

#: names of :mod:`driveline_id.api` available here, imported on first use
_API = ("fit", "read_params", "synth_speed", "synth_gearshift", "plot_fit",
        "Fit", "Model", "Validation", "Diagnosis", "Controller")


def __getattr__(name: str):
    if name == "api" or name in _API:
        import importlib

        api = importlib.import_module(".api", __name__)
        return api if name == "api" else getattr(api, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), "api", *_API])
